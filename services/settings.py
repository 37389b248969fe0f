"""All MonteScan settings in one place.

Every field can be set from the environment with the ``MONTESCAN_`` prefix, for example
``MONTESCAN_DATABASE_URL`` or ``MONTESCAN_MAX_UPLOAD_BYTES``. Settings are read once by the
entry points (CLI, API, worker) and passed down; nothing under ``services/`` reads the
environment itself.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Runtime configuration (embedded defaults: SQLite and a filesystem broker, no servers)."""

    model_config = SettingsConfigDict(env_prefix="MONTESCAN_", env_file=None, extra="ignore")

    storage_dir: Path = Field(Path("var"), description="Folder for uploads, results and embedded state.")
    database_url: str = Field("", description="SQLAlchemy URL; empty means SQLite in storage_dir.")
    broker_url: str = Field("", description="Celery broker URL; empty means the filesystem transport.")
    embedded: bool = Field(True, description="Single-machine mode: no servers, keys optional on localhost.")
    host: str = Field("127.0.0.1", description="Address the API binds to.")
    port: int = Field(8000, description="Port the API binds to.")

    max_upload_bytes: int = Field(512 * 1024 * 1024, description="Largest accepted upload.")
    max_points: int = Field(100_000_000, description="Largest point count of a point cloud.")
    max_image_pixels: int = Field(40_000_000, description="Largest image (width x height).")
    max_raster_pixels: int = Field(16_000_000, description="Largest density or occupancy map.")
    max_concurrent_jobs_per_key: int = Field(4, description="Unfinished jobs one API key may hold.")
    job_time_limit_s: int = Field(1800, description="Hard time limit of one job.")
    job_max_attempts: int = Field(3, description="Attempts before a job that kills workers fails.")

    job_heartbeat_s: float = Field(2.0, description="How often a running job proves its worker is alive.")
    job_stale_after_s: float = Field(30.0, description="A running job without a heartbeat this long is re-queued.")
    job_requeue_after_s: float = Field(600.0, description="A queued job untouched this long is published again.")
    progress_interval_s: float = Field(0.5, description="Least time between progress writes and cancellation reads.")
    queue_prefix: str = Field("", description="Prefix of queue names and Redis keys (isolates shared brokers).")
    public_url: str = Field("", description="Base URL of the API in webhook links; empty: http://host:port.")
    webhook_timeout_s: float = Field(5.0, description="Connect and read timeout of one webhook delivery.")
    webhook_max_attempts: int = Field(8, description="Deliveries of one webhook event before giving up.")
    webhook_retry_base_s: float = Field(5.0, description="First retry delay; doubles per attempt, with jitter.")
    webhook_max_response_bytes: int = Field(65536, description="Largest webhook response body read.")

    torch_threads: int = Field(
        0,
        description=(
            "Torch threads per worker process (the floor-plan search itself runs single-threaded: "
            "FloorplanOptions.threads); 0: cores / worker concurrency."
        ),
    )

    mcts_iterations: int = Field(500, description="Default MCTS iterations (the paper's N).")
    mcts_seconds: float = Field(
        90.0,
        description="Default wall-clock budget of one reconstruction, input to plan (CLI and API).",
    )
    resolution_m: float = Field(0.05, description="Default density-map resolution, metres per pixel.")

    def resolved_database_url(self) -> str:
        """The database URL, defaulting to a SQLite file in the storage folder."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.storage_dir / 'montescan.sqlite3').resolve()}"

    def resolved_broker_url(self) -> str:
        """The broker URL, defaulting to kombu's filesystem transport in the storage folder."""
        return self.broker_url or "filesystem://"


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """Settings from the environment, read once per process."""
    return Settings()
