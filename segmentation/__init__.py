"""silmocap: segmentation."""
