"""Benchmarks that need sockets, processes or Zenoh (`uav-replan bench`, gcs_bridge.cli.bench).

Each module provides `run(quick: bool, seed: int) -> dict` (plain JSON data)
and `format_table(result) -> str`; speed is reported against a baseline
timed in the same process, never as an absolute pass or fail.
"""
