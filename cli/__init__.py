"""The `drivebuckets` command line (thin: parses, calls the packages, prints)."""
