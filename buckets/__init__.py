"""Frame tags, the Parquet index, its stats and the weighted bucket sampler (issue 7)."""
