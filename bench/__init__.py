"""Benchmarks of ssl_omni_control; run them all with ``make bench``."""
