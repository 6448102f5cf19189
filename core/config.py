"""Service settings, read from the environment with the ``PANOPLAN_`` prefix.

Every limit is its own setting so an operator can change one without touching
the others. Unsafe combinations are refused at start-up (see the validators).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

MB = 1024 * 1024


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="PANOPLAN_", extra="ignore")

    # Where things live.
    data_dir: Path = Field(
        Path("panoplan-data"), description="Job files, the SQLite database and the embedded broker."
    )
    database_url: str | None = Field(
        None, description="SQLAlchemy URL; default: a SQLite file under the data directory."
    )
    broker_url: str | None = Field(
        None,
        description="Celery broker, e.g. redis://host:6379/0; default: the embedded "
        "filesystem broker under the data directory (one machine only).",
    )

    # Who may call.
    api_keys_file: Path | None = Field(None, description="File of `name:key` lines.")
    api_keys: str | None = Field(None, description="`name:key` pairs separated by commas.")
    admin_keys: str = Field(
        "admin", description="Comma-separated key names that may list all jobs."
    )
    allow_anonymous: bool = Field(
        False, description="Accept calls without a key (panoplan serve on loopback only)."
    )

    # Upload limits.
    max_panos: int = Field(200, ge=1, description="Panoramas per job.")
    max_image_bytes: int = Field(40 * MB, ge=1, description="Bytes per image.")
    max_image_pixels: int = Field(16384 * 8192, ge=1, description="Pixels per image.")
    max_layout_bytes: int = Field(50 * MB, ge=1, description="Bytes per layout JSON file.")
    max_layouts: int = Field(400, ge=1, description="Layout files per job.")
    max_upload_bytes: int = Field(
        2048 * MB, ge=1, description="Total bytes of one job's upload (one request or all PUTs)."
    )
    max_zip_entries: int = Field(1000, ge=1, description="Entries in an uploaded tour zip.")
    max_zip_uncompressed_bytes: int = Field(
        4096 * MB, ge=1, description="Uncompressed size of an uploaded tour zip."
    )

    # Results.
    max_active_jobs_per_key: int | None = Field(
        None,
        ge=1,
        description="Most jobs one API key may have uploading, queued or running at once "
        "(429 quota_exceeded beyond); no limit when unset.",
    )
    upload_ttl_s: int = Field(
        86400,
        gt=0,
        description="An incremental upload not committed this long after its creation fails "
        "as upload_expired and its files are removed.",
    )
    retention_s: int = Field(
        7 * 24 * 3600, ge=60, description="Seconds a finished job's files are kept."
    )
    cleanup_interval_s: float = Field(300.0, gt=0, description="How often expired files go.")

    # Workers.
    verify_chunks: int = Field(8, ge=1, description="Most verification chunks per job.")
    verify_min_chunk: int = Field(32, ge=1, description="Fewest hypotheses per chunk.")
    verify_chunks_per_process: int = Field(
        1, ge=1, description="Chunks per live worker process (more only adds hand-overs)."
    )
    stage_soft_time_limit_s: int = Field(3600, ge=1, description="Soft limit per stage task.")
    stage_hard_time_limit_s: int = Field(3900, ge=1, description="Hard limit per stage task.")
    visibility_timeout_s: int = Field(
        4 * 3600,
        ge=1,
        description="Redis redelivers an unacknowledged task after this; must exceed the hard limit.",
    )
    task_retries: int = Field(3, ge=0, description="Retries of a stage after a transient error.")
    touch_interval_s: float = Field(2.0, gt=0, description="How often a running task says so.")
    stall_timeout_s: float = Field(
        120.0,
        gt=0,
        description="A job silent this long is re-dispatched (lost message, dead worker).",
    )
    max_redispatches: int = Field(
        5,
        ge=1,
        description="Re-dispatches of one job before it fails as lost (a stage that kills its "
        "worker or hits the hard time limit every time).",
    )
    reconcile_interval_s: float = Field(
        10.0, gt=0, description="How often workers look for stalls."
    )
    progress_interval_s: float = Field(
        0.5, gt=0, description="Fewest seconds between progress writes."
    )
    worker_heartbeat_s: float = Field(5.0, gt=0, description="Worker heartbeat period.")
    worker_timeout_s: float = Field(30.0, gt=0, description="A worker silent this long is dead.")

    min_free_bytes: int = Field(
        512 * 2**20,
        ge=0,
        description="Uploads are refused (507) when they would leave the data directory's "
        "disk less free space than this.",
    )

    # Webhooks.
    webhook_retries: int = Field(6, ge=0, description="Retries of a failed webhook POST.")
    webhook_backoff_s: float = Field(2.0, gt=0, description="First retry delay; doubles each time.")
    webhook_timeout_s: float = Field(10.0, gt=0, description="Timeout of one webhook POST.")
    webhook_allow_private: bool = Field(
        False,
        description="Let webhooks go to private, loopback and link-local addresses (a "
        "deployment whose receivers are on its own network); otherwise public ones only.",
    )

    @model_validator(mode="after")
    def _refuse_unsafe(self) -> Settings:
        if self.stage_soft_time_limit_s >= self.stage_hard_time_limit_s:
            raise ValueError(
                "PANOPLAN_STAGE_SOFT_TIME_LIMIT_S must be below PANOPLAN_STAGE_HARD_TIME_LIMIT_S"
            )
        # Why: below the hard limit, Redis would hand a long stage to a second worker while
        # the first still runs it.
        if self.visibility_timeout_s < 2 * self.stage_hard_time_limit_s:
            raise ValueError(
                "PANOPLAN_VISIBILITY_TIMEOUT_S must be at least twice "
                "PANOPLAN_STAGE_HARD_TIME_LIMIT_S, or Redis runs a long stage twice at once"
            )
        return self

    @property
    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'panoplan.db').resolve()}"

    @property
    def embedded_broker(self) -> bool:
        return not self.broker_url or self.broker_url.startswith("filesystem://")

    @property
    def broker_dir(self) -> Path:
        return (self.data_dir / "broker").resolve()

    @property
    def resolved_broker_url(self) -> str:
        return self.broker_url or "filesystem://"

    @property
    def jobs_dir(self) -> Path:
        return self.data_dir / "jobs"

    @property
    def staging_dir(self) -> Path:
        return self.data_dir / "staging"

    @property
    def admin_names(self) -> set[str]:
        return {name.strip() for name in self.admin_keys.split(",") if name.strip()}


@lru_cache
def get_settings() -> Settings:
    return Settings()
