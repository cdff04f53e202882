"""Service settings, read from ``MOCAP_*`` environment variables (and a ``.env`` file)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_DATA_DIR = Path("data")


class Settings(BaseSettings):
    """Everything the API and the workers read from their environment."""

    model_config = SettingsConfigDict(env_prefix="MOCAP_", env_file=".env", extra="ignore")

    database_url: str = Field(
        f"sqlite:///{DEFAULT_DATA_DIR / 'mocap.sqlite'}",
        description="SQLAlchemy URL: sqlite:///path (one host) or postgresql+psycopg://...",
    )
    api_token: str | None = Field(None, description="When set, every write needs this bearer.")
    read_token: str | None = Field(
        None, description="When set (with api_token), reads need this bearer or api_token."
    )
    max_body_bytes: int = Field(16 * 1024 * 1024, gt=0, description="Largest request body.")
    max_work_units: int = Field(
        5_000_000_000, gt=0, description="Budget on particles x markers x frames per job."
    )
    max_batch_jobs: int = Field(10_000, gt=0, description="Most jobs one batch may create.")
    max_attempts: int = Field(3, ge=1, description="Runs of a job before it is failed.")
    lease_s: float = Field(30.0, gt=0, description="A claimed job's lease; renewed by heartbeat.")
    heartbeat_s: float = Field(10.0, gt=0, description="Seconds between lease renewals.")
    heartbeats_enabled: bool = Field(
        True, description="Renew leases while running. Off only to test that the tests catch it."
    )
    progress_s: float = Field(0.5, gt=0, description="Seconds between progress writes.")
    poll_s: float = Field(0.02, gt=0, description="Idle worker's wait between queue checks.")
    job_timeout_s: float = Field(6 * 3600.0, gt=0, description="A run is killed after this.")
    drain_finish_fraction: float = Field(
        0.9, ge=0, le=1, description="On SIGTERM, a job at least this far along is finished."
    )
    sqlite_busy_timeout_s: float = Field(60.0, gt=0, description="SQLite lock wait.")
    auto_migrate: bool = Field(
        True, description="Apply migrations when the API starts on SQLite (the embedded default)."
    )


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process's settings (read once)."""
    return Settings()
