"""Warnings a pipeline stage leaves for its job, one line each: ``job_dir/warnings.json``.

A stage that tolerated something the user should know of (the initialisation found fewer
persons than asked, or had to repair the masks) adds lines here; the task merges them into
the job record (``JobPublic.warnings``) after every frame and when the job ends, so they show
while the job runs and survive a resume (a line already there is not added twice).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

from worker.vision.files import write_atomic

JOB_WARNINGS_FILE = "warnings.json"


def read_job_warnings(job_dir: Path) -> list[str]:
    """The lines in ``job_dir/warnings.json`` ([] when there is none)."""
    path = Path(job_dir) / JOB_WARNINGS_FILE
    if not path.is_file():
        return []
    return [str(line) for line in json.loads(path.read_text(encoding="utf-8"))]


def add_job_warnings(job_dir: Path, lines: Iterable[str]) -> list[str]:
    """Append the new ``lines`` to ``job_dir/warnings.json``; returns all its lines."""
    current = read_job_warnings(job_dir)
    merged = merge_lines(current, lines)
    if merged != current:
        write_atomic(Path(job_dir) / JOB_WARNINGS_FILE, json.dumps(merged, indent=1).encode())
    return merged


def merge_lines(current: Iterable[str], new: Iterable[str]) -> list[str]:
    """``current`` followed by the lines of ``new`` not in it, in order."""
    out = list(current)
    for line in new:
        if line not in out:
            out.append(line)
    return out
