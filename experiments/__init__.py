"""Benchmarks, sweeps and paper experiments."""
