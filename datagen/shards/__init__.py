"""MCAP shards: the label schema, the writer, the reader."""
