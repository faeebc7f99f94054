"""silmocap: centerline."""
