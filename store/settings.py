"""Service settings, read from ``MOCAP_*`` environment variables (and a ``.env`` file)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from engine.limits import DEFAULT_MAX_WORK_UNITS, WORK_UNITS_FORMULA

DEFAULT_DATA_DIR = Path("data")
SECRET_VARIABLES = {"api_token": "MOCAP_API_TOKEN", "read_token": "MOCAP_READ_TOKEN"}


class ConfigurationError(ValueError):
    """The environment configures the service in a way it refuses to run with."""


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
    max_recording_bytes: int = Field(
        64 * 1024 * 1024, gt=0,
        description="Largest upload to POST /recordings (its own limit, not max_body_bytes).")
    max_work_units: int = Field(
        DEFAULT_MAX_WORK_UNITS, gt=0, description=f"Budget per job on {WORK_UNITS_FORMULA}."
    )
    max_batch_jobs: int = Field(10_000, gt=0, description="Most jobs one batch may create.")
    max_attempts: int = Field(3, ge=1, description="Runs of a job before it is failed.")
    lease_s: float = Field(30.0, gt=0, description="A claimed job's lease; renewed by heartbeat.")
    heartbeat_s: float = Field(10.0, gt=0, description="Seconds between lease renewals.")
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

    def check_secrets(self) -> None:
        """An empty token is a configuration error, not "authentication off" (unset the
        variable for that); nor can a token start or end with whitespace, which an HTTP
        header cannot carry."""
        for field, variable in SECRET_VARIABLES.items():
            value: str | None = getattr(self, field)
            if value is None:
                continue
            if not value.strip():
                raise ConfigurationError(
                    f"{variable} is set but empty: set it to a secret, or unset it to run "
                    "without that token")
            if value != value.strip():
                raise ConfigurationError(
                    f"{variable} starts or ends with whitespace, which an Authorization "
                    "header cannot carry: remove it")


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process's settings (read once)."""
    return Settings()
