"""Where things live in the data store (a folder, or the shared docker volume ``/data``).

    <data_dir>/
      api_keys.json                     hashed API keys (server.auth)
      redis/                            embedded Redis: appendonly.aof, redis.url, log
      tmp/<uuid>/                       uploads being received and validated
      calibrations/<id>/meta.json       owner + CalibrationPublic
      calibrations/<id>/calibration.json  normalised; original/ holds the uploaded file(s)
      sequences/<id>/meta.json          owner + SequencePublic
      sequences/<id>/bundle/            the unpacked, validated bundle
      templates/<id>/meta.json          owner + TemplatePublic
      templates/<id>/template.glb
      jobs/<id>/job.json                the job's resolved request (JobSpec)
      jobs/<id>/calibration.json        the calibration the job uses
      jobs/<id>/checkpoints/<frame>.*   one per finished frame (written atomically)
      jobs/<id>/results/                what GET /v1/jobs/{id}/results serves
      jobs/<id>/error.txt               the traceback of a failed job

Every process derives paths from ``data_dir`` alone, so the server and workers on other
machines only need the same volume mounted (at any path).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

RESOURCE_KINDS = ("calibrations", "sequences", "templates", "jobs")


@dataclass(frozen=True)
class DataLayout:
    """Paths under one data dir."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root).expanduser().resolve())

    def ensure(self) -> None:
        """Create the top-level folders."""
        for name in (*RESOURCE_KINDS, "tmp", "redis"):
            (self.root / name).mkdir(parents=True, exist_ok=True)

    @property
    def keys_file(self) -> Path:
        return self.root / "api_keys.json"

    @property
    def redis_dir(self) -> Path:
        return self.root / "redis"

    @property
    def tmp_dir(self) -> Path:
        return self.root / "tmp"

    def resource_dir(self, kind: str, resource_id: str) -> Path:
        if kind not in RESOURCE_KINDS:
            raise ValueError(f"unknown resource kind {kind!r}; expected one of {RESOURCE_KINDS}")
        return self.root / kind / resource_id

    def bundle_dir(self, sequence_id: str) -> Path:
        return self.resource_dir("sequences", sequence_id) / "bundle"

    def calibration_file(self, calibration_id: str) -> Path:
        return self.resource_dir("calibrations", calibration_id) / "calibration.json"

    def template_file(self, template_id: str) -> Path:
        return self.resource_dir("templates", template_id) / "template.glb"

    def job_dir(self, job_id: str) -> Path:
        return self.resource_dir("jobs", job_id)

    def checkpoint_dir(self, job_id: str) -> Path:
        return self.job_dir(job_id) / "checkpoints"

    def results_dir(self, job_id: str) -> Path:
        return self.job_dir(job_id) / "results"
