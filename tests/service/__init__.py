"""Shared fixtures and helpers of the service tests (tests/store, tests/api, tests/worker)."""
