"""Worker processes: claim jobs from the database queue, run the engine in a child process,
store results. ``python -m worker --concurrency N``."""
