"""Settings of a queue worker process (``troupe worker``), from ``TROUPE_*`` variables."""

from __future__ import annotations

from pathlib import Path

from pydantic import AliasChoices, Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from worker.jobs.connection import DEFAULT_QUEUE

DEFAULT_DATA_DIR = Path("data")
"""Data store folder when TROUPE_DATA_DIR is not set (relative to the working directory)."""

LEASE_TTL_S = 15.0
"""Seconds a job's lease lives without a refresh: a worker silent this long is lost."""

REAP_INTERVAL_S = 5.0
"""Seconds between two scans for jobs of lost workers (so a SIGKILLed worker's job is back
in the queue within LEASE_TTL_S + REAP_INTERVAL_S = 20 s)."""

MAX_ATTEMPTS = 5
"""Starts of one job (first run plus resumes after a lost worker) before it is failed."""


class WorkerSettings(BaseSettings):
    """One worker process. ``redis_url`` (TROUPE_REDIS_URL, or REDIS_URL) unset: the data
    dir's embedded Redis."""

    model_config = SettingsConfigDict(env_prefix="TROUPE_", extra="ignore", populate_by_name=True)

    data_dir: Path = DEFAULT_DATA_DIR
    redis_url: str | None = Field(
        default=None, validation_alias=AliasChoices("TROUPE_REDIS_URL", "REDIS_URL")
    )
    queue_name: str = DEFAULT_QUEUE
    lease_ttl_s: float = Field(default=LEASE_TTL_S, gt=0.0)
    reap_interval_s: float = Field(default=REAP_INTERVAL_S, gt=0.0)
    max_attempts: int = Field(default=MAX_ATTEMPTS, ge=1)
    log_level: str = "INFO"
