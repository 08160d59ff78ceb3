"""Benchmarks, each printed beside a baseline measured in the same run: ``python -m bench NAME``."""
