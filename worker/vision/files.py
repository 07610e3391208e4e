"""Files written atomically: a temporary file in the same folder, fsynced, then renamed.

``os.replace`` is atomic on POSIX, so a process killed mid-write leaves the old file or the
new one, never a torn one. Results, checkpoints, job records and keys are all written so.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any


def write_atomic(path: Path | str, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temp file in the same folder, fsync, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)  # the rename itself survives a power cut
    finally:
        os.close(dir_fd)
    return path


def write_json_atomic(path: Path | str, data: Any) -> Path:
    """``write_atomic`` of ``data`` as UTF-8 JSON (sorted keys: same data, same bytes)."""
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return write_atomic(path, text.encode("utf-8"))
