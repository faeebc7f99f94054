"""silmocap: data_tools."""
