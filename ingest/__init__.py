"""Layer 2, ingest: every source (simulator runs, field logs) becomes contract MCAP with an integrity report.

One module per format (``csvlog``, ``rosbag``, ``ulog``, ``dataflash``, ``witmotion``, ``matlab``,
``simrun``), each ``sniff(head) -> bool`` and ``read(path, mapping) -> Source``; ``runner`` finds
and batches runs; ``base`` screens, reports and writes.
"""
