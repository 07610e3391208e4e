"""Settings of the API server process (``troupe serve``), from ``TROUPE_*`` variables."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import AliasChoices, Field, SecretStr, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from worker.jobs.connection import DEFAULT_QUEUE
from worker.jobs.settings import DEFAULT_DATA_DIR

GIB = 1024**3

MAX_UPLOAD_BYTES = 8 * GIB
"""Largest request body accepted (a zipped bundle), bytes; larger answers 413."""

MAX_UNZIPPED_BYTES = 32 * GIB
"""Most bytes one archive may unpack to, counted while unpacking (zip bombs), bytes."""

MAX_ZIP_ENTRIES = 200_000
"""Most entries one archive may hold."""

MAX_COMPRESSION_RATIO = 1000.0
"""Largest uncompressed / compressed size of one archive entry of RATIO_MIN_BYTES or more
(DEFLATE cannot exceed about 1032; nested or crafted bombs can)."""

MAX_CALIBRATION_BYTES = 16 * 1024**2
"""Largest calibration upload, bytes."""

MAX_TEMPLATE_BYTES = 512 * 1024**2
"""Largest template (.glb) upload, bytes."""

MAX_JSON_BYTES = 1024**2
"""Largest request body of every route but the uploads (the JSON of POST /v1/jobs), bytes;
larger answers 413."""

DEFAULT_JOB_TIMEOUT_S = 24 * 3600.0
"""Hard limit of one run of a job, seconds."""

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8000

PLACEHOLDER_SECRETS = frozenset({"changeme", "changethis", "secret", "password", "troupe"})
"""Values refused for TROUPE_API_KEY outside development."""

MIN_SECRET_LENGTH = 16
"""Shortest TROUPE_API_KEY accepted outside development, characters."""


class Settings(BaseSettings):
    """The API server. ``redis_url`` (TROUPE_REDIS_URL, or REDIS_URL) unset: the data
    dir's embedded Redis is started.

    ``api_key`` (TROUPE_API_KEY) is an optional bootstrap key (owner ``env``) for
    deployments that pass a secret in (docker compose); keys made with ``troupe keys create``
    live hashed in the data dir.
    """

    model_config = SettingsConfigDict(env_prefix="TROUPE_", extra="ignore", populate_by_name=True)

    environment: Literal["development", "production"] = "development"
    data_dir: Path = DEFAULT_DATA_DIR
    redis_url: str | None = Field(
        default=None, validation_alias=AliasChoices("TROUPE_REDIS_URL", "REDIS_URL")
    )
    queue_name: str = DEFAULT_QUEUE
    host: str = DEFAULT_HOST
    port: int = Field(default=DEFAULT_PORT, ge=0, le=65535)
    api_key: SecretStr | None = None
    max_upload_bytes: int = Field(default=MAX_UPLOAD_BYTES, gt=0)
    max_unzipped_bytes: int = Field(default=MAX_UNZIPPED_BYTES, gt=0)
    max_zip_entries: int = Field(default=MAX_ZIP_ENTRIES, gt=0)
    max_compression_ratio: float = Field(default=MAX_COMPRESSION_RATIO, gt=1.0)
    max_calibration_bytes: int = Field(default=MAX_CALIBRATION_BYTES, gt=0)
    max_template_bytes: int = Field(default=MAX_TEMPLATE_BYTES, gt=0)
    max_json_bytes: int = Field(default=MAX_JSON_BYTES, gt=0)
    upload_check_images: Literal["first", "all"] = "all"
    job_timeout_s: float = Field(default=DEFAULT_JOB_TIMEOUT_S, gt=0.0)

    @model_validator(mode="after")
    def _no_placeholder_secret(self) -> Settings:
        if self.environment != "development" and self.api_key is not None:
            value = self.api_key.get_secret_value()
            if value.lower() in PLACEHOLDER_SECRETS or len(value) < MIN_SECRET_LENGTH:
                raise ValueError(
                    "TROUPE_API_KEY is a placeholder or shorter than "
                    f"{MIN_SECRET_LENGTH} characters; set a real secret outside development"
                )
        return self
