"""Benchmarks of the pure method (`uav-replan bench allocation|paths|scale`).

Same shape as gcs_bridge.bench: `run(quick, seed) -> dict` and
`format_table(result) -> str`, ratios against baselines run in the same process.
"""
