"""Service tests: store."""
