"""Ingestion: RealSense bags and the raw layout to a cropped, merged, per-configuration
point-cloud dataset (``configurations.parquet``, ``points.parquet``, ``dataset.json``)."""
