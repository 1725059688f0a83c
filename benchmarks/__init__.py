"""Benchmarks: figures to report (rates, statistics), not pass/fail tests."""
