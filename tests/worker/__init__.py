"""Service tests: worker."""
