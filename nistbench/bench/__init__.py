"""Benchmark harness: metrics (``metrics``); the protocols and `nistbench eval` build on them."""
