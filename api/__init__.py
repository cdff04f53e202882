"""The HTTP API (FastAPI): jobs, results, batches, presets, health. See README "Service"."""
