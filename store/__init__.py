"""Persistence shared by the API and the workers: settings, tables, sessions, the job queue.

One database holds both the queue (the ``jobs`` table) and the results, so a job's state has
one source of truth. SQLite (one host, the embedded default) or PostgreSQL (many machines).
"""
