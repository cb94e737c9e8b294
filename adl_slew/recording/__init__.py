"""MCAP recordings without a running graph: writing, reading, recovery, offline bags."""
