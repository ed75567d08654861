"""Exports: a dataset as Parquet tables (``parquet``) and as a LeRobot v3.0 dataset (``lerobot``)."""
