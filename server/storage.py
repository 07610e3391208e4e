"""Uploaded resources in the data store: ``<kind>/<id>/meta.json`` (owner + public model)
beside the files, created by renaming a fully validated staging folder into place.

An upload is received and checked in ``tmp/<uuid>/``; only when everything is valid is that
folder renamed to ``<kind>/<id>/`` (one ``os.replace``, atomic on one file system), so a bad
or interrupted upload never changes what is stored, and a failed one leaves nothing behind.
"""

from __future__ import annotations

import json
import re
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import TypeVar

from pydantic import BaseModel

from worker.jobs.layout import DataLayout
from worker.vision.files import write_atomic

META_FILE = "meta.json"

ID_PREFIXES = {"calibrations": "cal", "sequences": "seq", "templates": "tpl", "jobs": "job"}
"""Id prefix per resource kind: ids read ``<prefix>_<16 hex digits>``."""

_ID = re.compile(r"^[a-z]{3}_[0-9a-f]{16}$")

M = TypeVar("M", bound=BaseModel)


def utcnow() -> datetime:
    """Now, UTC (creation times of resources)."""
    return datetime.now(UTC)


def new_id(kind: str) -> str:
    return f"{ID_PREFIXES[kind]}_{uuid.uuid4().hex[:16]}"


def valid_id(kind: str, resource_id: str) -> bool:
    """Whether ``resource_id`` has the shape of an id of ``kind`` (so it is safe in a path)."""
    return bool(_ID.match(resource_id)) and resource_id.startswith(ID_PREFIXES[kind] + "_")


class ResourceStore:
    """Calibrations, sequences and templates under one data dir, by owner."""

    def __init__(self, layout: DataLayout) -> None:
        self.layout = layout

    @contextmanager
    def staging(self) -> Iterator[Path]:
        """A fresh folder under ``tmp/``, removed on exit unless :meth:`commit` moved it."""
        folder = self.layout.tmp_dir / uuid.uuid4().hex
        folder.mkdir(parents=True)
        try:
            yield folder
        finally:
            shutil.rmtree(folder, ignore_errors=True)

    def commit(self, staging: Path, kind: str, resource_id: str, owner: str, public: BaseModel):
        """Write the metadata into ``staging`` and rename it to ``<kind>/<resource_id>``."""
        meta = {"owner": owner, "public": public.model_dump(mode="json")}
        write_atomic(staging / META_FILE, (json.dumps(meta, indent=1) + "\n").encode("utf-8"))
        target = self.layout.resource_dir(kind, resource_id)
        target.parent.mkdir(parents=True, exist_ok=True)
        staging.rename(target)

    def _meta(self, kind: str, resource_id: str) -> dict | None:
        if not valid_id(kind, resource_id):
            return None
        path = self.layout.resource_dir(kind, resource_id) / META_FILE
        try:
            return json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None

    def get(self, kind: str, resource_id: str, owner: str, model: type[M]) -> M | None:
        """The resource's public model when it exists and belongs to ``owner``; else None."""
        meta = self._meta(kind, resource_id)
        if meta is None or meta.get("owner") != owner:
            return None
        return model.model_validate(meta["public"])

    def list(self, kind: str, owner: str, model: type[M]) -> list[M]:
        """The owner's resources of ``kind``, newest first."""
        folder = self.layout.root / kind
        found: list[M] = []
        if folder.is_dir():
            for entry in folder.iterdir():
                meta = self._meta(kind, entry.name)
                if meta is not None and meta.get("owner") == owner:
                    found.append(model.model_validate(meta["public"]))
        return sorted(found, key=lambda m: getattr(m, "created_at", 0), reverse=True)

    def delete(self, kind: str, resource_id: str) -> None:
        """Remove the resource folder (rename first, so readers never see half of it)."""
        target = self.layout.resource_dir(kind, resource_id)
        if not target.exists():
            return
        trash = self.layout.tmp_dir / f"deleted-{uuid.uuid4().hex}"
        target.rename(trash)
        shutil.rmtree(trash, ignore_errors=True)
