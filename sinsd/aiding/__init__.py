"""Aiding of the navigation model: GNSS measurements, their quality checks and gating,
rest detection and alignment (docs/aiding.md)."""
