"""Benchmarks and the ``ocrl`` command line (``benchmarks.cli``)."""
