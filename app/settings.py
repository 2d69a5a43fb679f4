"""Studio configuration from ``STUDIO_*`` environment variables.

See docs/architecture.md, "Configuration", and the README."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Everything the server, the worker and the CLI read from the environment."""

    model_config = SettingsConfigDict(env_prefix="STUDIO_", extra="ignore")

    data_dir: Path = Path("studio-data")
    database_url: str | None = None  # default: SQLite file in data_dir
    max_upload_mb: float = Field(2048.0, gt=0, le=1_000_000)
    max_video_s: float = Field(120.0, gt=0, le=36_000)
    g1_mjcf: Path | None = None
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    viewer_port: int = Field(8080, ge=0, le=65535)
    # job queue
    lease_s: float = Field(30.0, gt=0.2, le=3600)
    max_attempts: int = Field(3, ge=1, le=100)
    reap_interval_s: float = Field(2.0, gt=0, le=600)
    # a job's event stream closes after this long (an EventSource reconnects): no connection
    # is held without end by a job that never finishes
    sse_max_s: float = Field(3600.0, gt=0, le=86_400)
    # per-token limits (429 + Retry-After): a runaway script's brake, far above normal use
    max_queued_jobs: int = Field(500, ge=1, le=1_000_000)
    rate_limit_per_min: int = Field(30_000, ge=1, le=100_000_000)
    # `studio serve`'s local workers: restarts allowed per 10 minutes before it gives up
    worker_restarts: int = Field(10, ge=0, le=10_000)
    # comma-separated module names holding extra job kinds / worker handlers (tests only)
    extra_job_modules: str = ""

    @property
    def db_url(self) -> str:
        """The effective SQLAlchemy URL: STUDIO_DATABASE_URL or ``<data_dir>/studio.db``."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'studio.db').resolve()}"

    @property
    def blob_dir(self) -> Path:
        return self.data_dir / "blobs"

    @property
    def frames_dir(self) -> Path:
        return self.data_dir / "frames"

    @property
    def max_upload_bytes(self) -> int:
        return int(self.max_upload_mb * 1024 * 1024)

    @property
    def extra_modules(self) -> list[str]:
        return [m.strip() for m in self.extra_job_modules.split(",") if m.strip()]


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings, read once from the environment."""
    return Settings()
