"""Session fixtures of the info cache and dataset pipeline (owned by the dataset area)."""
