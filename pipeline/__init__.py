"""silmocap: pipeline."""
