"""Layer 2, analysis: polars pipelines over contract MCAP files (DSE, peaks, comparisons, windows)."""
