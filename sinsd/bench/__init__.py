"""Benchmarks: commands that print figures (medians, spreads, p99), never timed assertions."""
