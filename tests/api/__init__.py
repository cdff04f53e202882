"""Service tests: api."""
