"""Layer 2, ingest: every source (simulator runs, field logs) becomes contract MCAP with an integrity report."""
