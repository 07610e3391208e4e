"""Per-frame checkpoints, written atomically, and the frame a resumed job starts from.

A checkpoint is a file ``<checkpoint_dir>/<frame_index:06d>.<ext>`` written after frame
``frame_index`` (0-based) is finished, holding what the next frame needs (poses, surfaces,
appearance models for the capture pipeline). Files are written to a temporary name in the same
folder, fsynced and renamed (``os.replace`` is atomic on POSIX), so a worker killed mid-write
leaves either the old set or the new file, never a torn one. A job resumes at
``last_finished_frame() + 1``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from worker.vision.files import write_json_atomic

FRAME_DIGITS = 6
"""Zero-padded width of the frame index in checkpoint file names."""

_NAME = re.compile(r"^(\d+)\.[A-Za-z0-9]+$")


def checkpoint_path(checkpoint_dir: Path | str, frame_index: int, ext: str = "json") -> Path:
    """``<checkpoint_dir>/<frame_index:06d>.<ext>``."""
    if frame_index < 0:
        raise ValueError(f"frame_index must be >= 0, got {frame_index}")
    return Path(checkpoint_dir) / f"{frame_index:0{FRAME_DIGITS}d}.{ext}"


def save_checkpoint(checkpoint_dir: Path | str, frame_index: int, state: dict[str, Any]) -> Path:
    """Write the JSON checkpoint of finished frame ``frame_index`` atomically."""
    return write_json_atomic(checkpoint_path(checkpoint_dir, frame_index), state)


def load_checkpoint(checkpoint_dir: Path | str, frame_index: int) -> dict[str, Any]:
    """Read the JSON checkpoint of frame ``frame_index`` (FileNotFoundError when absent)."""
    return json.loads(checkpoint_path(checkpoint_dir, frame_index).read_text(encoding="utf-8"))


def finished_frames(checkpoint_dir: Path | str) -> list[int]:
    """Frame indices that have a checkpoint file, sorted (temporary files are ignored)."""
    folder = Path(checkpoint_dir)
    if not folder.is_dir():
        return []
    found = set()
    for entry in folder.iterdir():
        match = _NAME.match(entry.name)
        if match and entry.is_file():
            found.add(int(match.group(1)))
    return sorted(found)


def last_finished_frame(checkpoint_dir: Path | str) -> int | None:
    """Highest frame index with a checkpoint, or None when there is none."""
    frames = finished_frames(checkpoint_dir)
    return frames[-1] if frames else None


def resume_frame(checkpoint_dir: Path | str) -> int:
    """The frame a (re)started job begins with: one past the last checkpoint, else 0."""
    last = last_finished_frame(checkpoint_dir)
    return 0 if last is None else last + 1
