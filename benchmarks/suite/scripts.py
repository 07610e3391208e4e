"""Running the existing benchmark scripts (benchmarks/bench_*.py) with ``--json``: each stays
runnable by hand, and the suite reports exactly what the script measured and the command."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[1]
REPO_ROOT = BENCHMARKS.parent


class ScriptError(RuntimeError):
    """A benchmark script failed; carries the end of its output."""


@dataclass
class ScriptResult:
    """What a script wrote to its --json file, its printed table, command and wall seconds."""

    data: dict
    stdout: str
    command: str
    wall_s: float


def run_script(name: str, args: list[str], json_path: Path) -> ScriptResult:
    """Run ``benchmarks/<name> ARGS --json JSON_PATH`` with this interpreter, from the repo
    root; the JSON it wrote. ScriptError when it exits non-zero or writes no JSON."""
    argv = [str(BENCHMARKS / name), *args, "--json", str(json_path)]
    shown = shlex.join(["python", f"benchmarks/{name}", *args, "--json", json_path.name])
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, *argv], cwd=REPO_ROOT, capture_output=True, text=True, check=False
    )
    wall = time.perf_counter() - t0
    if out.returncode != 0 or not json_path.is_file():
        tail = (out.stdout + out.stderr)[-3000:]
        raise ScriptError(f"{shown} exited with {out.returncode}:\n{tail}")
    return ScriptResult(json.loads(json_path.read_text()), out.stdout, shown, wall)
