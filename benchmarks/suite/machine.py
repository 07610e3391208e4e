"""The machine a benchmark ran on, read from /proc, and the command that ran it."""

from __future__ import annotations

import os
import platform
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

KIB = 1024
GIB = 1024**3


@dataclass(frozen=True)
class Machine:
    """CPU model, logical cores, RAM (GiB), Python and the git commit of the checkout."""

    cpu_model: str
    cores: int
    ram_gib: float
    python: str
    commit: str

    def describe(self) -> str:
        return (
            f"{self.cpu_model}, {self.cores} cores, {self.ram_gib:.1f} GiB RAM; "
            f"Python {self.python}; commit {self.commit}"
        )


def _cpu_model(cpuinfo: str) -> str:
    for line in cpuinfo.splitlines():
        if line.lower().startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def _ram_gib(meminfo: str) -> float:
    for line in meminfo.splitlines():
        if line.startswith("MemTotal:"):
            return int(line.split()[1]) * KIB / GIB
    return 0.0


def _commit(repo: Path) -> str:
    try:
        out = subprocess.run(
            ["git", "-C", str(repo), "describe", "--always", "--dirty"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    return out.stdout.strip() or "unknown"


def machine(repo: Path) -> Machine:
    """This machine (Linux /proc/cpuinfo and /proc/meminfo)."""
    read = lambda p: Path(p).read_text() if Path(p).exists() else ""  # noqa: E731
    return Machine(
        cpu_model=_cpu_model(read("/proc/cpuinfo")),
        cores=os.cpu_count() or 1,
        ram_gib=_ram_gib(read("/proc/meminfo")),
        python=platform.python_version(),
        commit=_commit(repo),
    )


def load_average() -> str:
    """The 1/5/15-minute load averages now (/proc/loadavg), for reading the timings."""
    path = Path("/proc/loadavg")
    return " ".join(path.read_text().split()[:3]) if path.exists() else "unknown"


def command_line(argv: list[str] | None = None) -> str:
    """The command that ran this process, shell-quoted, with the interpreter as ``python``."""
    argv = sys.argv if argv is None else argv
    return shlex.join(["python", *argv])
