"""Worker-count benchmark through the real service: ``troupe serve`` (embedded Redis, a
temporary data dir), one synthetic bundle uploaded with the Python client, and for each worker
count N: J jobs queued together on it, N ``troupe worker`` processes started, every job
waited for, the workers stopped (SIGTERM).

Throughput is frames per minute over the window from the first job's ``started_at`` to the
last job's ``finished_at`` (the server's records: worker start-up is outside it); the wall
time from starting the workers to the last job done is given beside it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import httpx

from client.client import TroupeClient
from server.auth import create_key
from worker.jobs.embedded_redis import free_port
from worker.jobs.layout import DataLayout

#: Seconds ``troupe serve`` may take to answer /healthz.
SERVER_START_TIMEOUT_S = 90.0
#: Seconds all jobs of one worker count may take.
JOBS_TIMEOUT_S = 1800.0
#: Seconds a worker may take to stop after SIGTERM (it finishes its frame).
STOP_TIMEOUT_S = 60.0
#: Seconds between two polls of a job.
POLL_S = 0.25


class ServiceBenchError(RuntimeError):
    """The service did not start, or a job failed."""


@dataclass
class WorkerCountResult:
    """One worker count: jobs, frames, seconds of the processing window and of the wall."""

    workers: int
    jobs: int
    frames: int
    window_s: float
    wall_s: float

    @property
    def frames_per_minute(self) -> float:
        return 60.0 * self.frames / self.window_s if self.window_s > 0 else float("nan")

    def to_dict(self) -> dict:
        return asdict(self) | {"frames_per_minute": self.frames_per_minute}


def _troupe() -> list[str]:
    """The ``troupe`` command of this interpreter's environment."""
    exe = Path(sys.executable).with_name("troupe")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "worker.cli.main"]


def _env(data_dir: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("TROUPE_")}
    env.pop("REDIS_URL", None)
    env.update(TROUPE_DATA_DIR=str(data_dir), TROUPE_LOG_LEVEL="WARNING")
    return env


def _start(argv: list[str], data_dir: Path, log: Path) -> subprocess.Popen:
    with open(log, "ab") as fh:  # the child keeps its own descriptor
        return subprocess.Popen(
            argv,
            env=_env(data_dir),
            stdout=fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )


def _stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _wait_healthy(url: str, process: subprocess.Popen, log: Path) -> None:
    deadline = time.monotonic() + SERVER_START_TIMEOUT_S
    while True:
        if process.poll() is not None:
            raise ServiceBenchError(f"troupe serve exited:\n{log.read_text()[-3000:]}")
        try:
            if httpx.get(f"{url}/healthz", timeout=1.0).status_code == 200:
                return
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline:
            raise ServiceBenchError(f"troupe serve did not start:\n{log.read_text()[-3000:]}")
        time.sleep(0.2)


def worker_counts(
    bundle: Path, frames: int, counts: list[int], jobs: int, tmp: Path
) -> list[WorkerCountResult]:
    """Run the benchmark (module docstring) on ``bundle`` (``frames`` frames); one result per
    worker count."""
    data_dir = tmp / "data"
    data_dir.mkdir(parents=True, exist_ok=True)
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    server_log = tmp / "server.log"
    server = _start(
        [*_troupe(), "serve", "--host", "127.0.0.1", "--port", str(port)], data_dir, server_log
    )
    results = []
    try:
        _wait_healthy(url, server, server_log)
        key = create_key(DataLayout(data_dir).keys_file, "bench")[1]
        with TroupeClient(url, key) as client:
            sequence = client.upload_sequence(bundle, name=bundle.name)
            for n in counts:
                ids = [client.submit(sequence.id).id for _ in range(jobs)]
                t0 = time.monotonic()
                workers = [
                    _start([*_troupe(), "worker"], data_dir, tmp / f"worker{n}_{k}.log")
                    for k in range(n)
                ]
                try:
                    done = [client.wait(i, timeout_s=JOBS_TIMEOUT_S, poll_s=POLL_S) for i in ids]
                    wall = time.monotonic() - t0
                finally:
                    for w in workers:
                        _stop(w)
                failed = [j for j in done if j.state.value != "succeeded"]
                if failed:
                    raise ServiceBenchError(
                        f"{len(failed)} job(s) did not succeed with {n} workers: "
                        f"{failed[0].state.value} {failed[0].error}"
                    )
                start = min(j.started_at for j in done)
                end = max(j.finished_at for j in done)
                results.append(
                    WorkerCountResult(n, jobs, jobs * frames, (end - start).total_seconds(), wall)
                )
    finally:
        _stop(server)
    return results
