"""API keys: created once (``troupe keys create``), stored hashed, checked in constant time.

A key reads ``trp_<key id>_<secret>``; the data dir's ``api_keys.json`` keeps, per key id, a
random salt and HMAC-SHA256(salt, key), never the key. A request's key is looked up by its id
and compared with ``hmac.compare_digest``. The key id is the owner of everything uploaded
with that key: another key's resources answer 404, exactly like unknown ids.

The optional bootstrap key from the settings (TROUPE_API_KEY) has the owner ``env``.
"""

from __future__ import annotations

import fcntl
import hashlib
import hmac
import json
import os
import re
import secrets
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from worker.vision.files import write_atomic

KEY_PREFIX = "trp"
KEY_ID_BYTES = 6
"""Key id length, bytes (12 hex digits)."""
SECRET_BYTES = 32
"""Random secret per key, bytes (256 bits)."""
SALT_BYTES = 16
ENV_OWNER = "env"
"""Owner of the bootstrap key from TROUPE_API_KEY."""

_KEY_FORMAT = re.compile(rf"^{KEY_PREFIX}_([0-9a-f]{{{2 * KEY_ID_BYTES}}})_([A-Za-z0-9_-]+)$")


@dataclass(frozen=True)
class KeyRecord:
    """One stored key (no secret): id (= owner), label, salt and hash (hex), creation time."""

    id: str
    label: str
    salt: str
    hash: str
    created_at: str


def _digest(salt_hex: str, key: str) -> bytes:
    return hmac.new(bytes.fromhex(salt_hex), key.encode("utf-8"), hashlib.sha256).digest()


@contextmanager
def _locked(path: Path):
    """Exclusive lock on ``path``.lock for read-modify-write of the keys file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(f"{path}.lock", os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def _read(path: Path) -> list[KeyRecord]:
    if not path.is_file():
        return []
    data = json.loads(path.read_text(encoding="utf-8"))
    return [KeyRecord(**entry) for entry in data.get("keys", [])]


def _write(path: Path, records: list[KeyRecord]) -> None:
    data = {"keys": [r.__dict__ for r in records]}
    write_atomic(path, (json.dumps(data, indent=1) + "\n").encode("utf-8"))
    os.chmod(path, 0o600)


def create_key(keys_file: Path, label: str = "") -> tuple[KeyRecord, str]:
    """Make a new key; returns its record and the key itself (shown once, never stored)."""
    key_id = secrets.token_hex(KEY_ID_BYTES)
    key = f"{KEY_PREFIX}_{key_id}_{secrets.token_urlsafe(SECRET_BYTES)}"
    salt = secrets.token_hex(SALT_BYTES)
    record = KeyRecord(
        id=key_id,
        label=label,
        salt=salt,
        hash=_digest(salt, key).hex(),
        created_at=datetime.now(UTC).isoformat(timespec="seconds"),
    )
    with _locked(keys_file):
        _write(keys_file, [*_read(keys_file), record])
    return record, key


def list_keys(keys_file: Path) -> list[KeyRecord]:
    return _read(keys_file)


def revoke_key(keys_file: Path, key_id: str) -> bool:
    """Remove key ``key_id``; False when there was none."""
    with _locked(keys_file):
        records = _read(keys_file)
        kept = [r for r in records if r.id != key_id]
        if len(kept) == len(records):
            return False
        _write(keys_file, kept)
    return True


class KeyRing:
    """Checks presented keys against the keys file (re-read when it changes) and the
    bootstrap key."""

    def __init__(self, keys_file: Path, bootstrap_key: str | None = None) -> None:
        self.keys_file = keys_file
        self._bootstrap = (
            None if not bootstrap_key else hashlib.sha256(bootstrap_key.encode()).digest()
        )
        self._lock = threading.Lock()
        self._stamp: tuple[int, int] | None = None
        self._records: dict[str, KeyRecord] = {}

    def _current(self) -> dict[str, KeyRecord]:
        try:
            stat = self.keys_file.stat()
            stamp = (stat.st_mtime_ns, stat.st_size)
        except FileNotFoundError:
            stamp = None
        with self._lock:
            if stamp != self._stamp:
                self._records = {r.id: r for r in _read(self.keys_file)} if stamp else {}
                self._stamp = stamp
            return self._records

    def owner(self, key: str) -> str | None:
        """The owner of ``key``, or None when it is not a valid key."""
        if self._bootstrap is not None and hmac.compare_digest(
            hashlib.sha256(key.encode()).digest(), self._bootstrap
        ):
            return ENV_OWNER
        match = _KEY_FORMAT.match(key)
        record = self._current().get(match.group(1)) if match else None
        if record is None:
            # Same work for unknown ids, so timing does not tell which ids exist.
            _digest("00" * SALT_BYTES, key)
            return None
        if hmac.compare_digest(_digest(record.salt, key), bytes.fromhex(record.hash)):
            return record.id
        return None
