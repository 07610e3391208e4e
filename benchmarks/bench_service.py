"""Benchmark: the capture service over loopback. (1) Upload throughput of a big bundle (2 GB
by default) with the server process's resident memory sampled all along; (2) latency of
``GET /v1/jobs/{id}`` with 50 concurrent clients.

Run: .venv/bin/python benchmarks/bench_service.py [--size-gb 2] [--clients 50]
     [--requests 40] [--cameras 4] [--width 1000] [--height 1000]
Prints tables; asserts nothing.

The server is ``python -m server`` in its own process, on a temporary data dir, with its
embedded Redis (no worker runs, so the job stays queued). The bundle is a zip (stored, not
deflated: PNGs are compressed already) of random-noise PNGs, written entry by entry to a
temporary file (a few distinct images per camera, reused, so generating it costs little) and
uploaded with ``client.TroupeClient.upload_sequence``, which streams it from the file.
Upload MB/s are given for the body alone (first to last byte sent) and to the 201 answer
(the server then unpacks the zip and decodes every image to validate it).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import httpx
import numpy as np

from client.client import Timeouts, TroupeClient
from server.auth import create_key
from worker.jobs.embedded_redis import free_port
from worker.jobs.layout import DataLayout
from worker.vision.calibration import synthetic_ring, write_calibration_json

REPO_ROOT = Path(__file__).resolve().parents[1]

DEFAULT_SIZE_GB = 2.0
"""Size of the uploaded bundle, gigabytes (10^9 bytes)."""

DEFAULT_CLIENTS = 50
DEFAULT_REQUESTS_PER_CLIENT = 40
"""Concurrent GET clients, and timed requests each sends one after the other (on one
keep-alive connection, opened by one untimed request first)."""

DEFAULT_CAMERAS = 4
DEFAULT_WIDTH = DEFAULT_HEIGHT = 1000
"""Bundle cameras and image size, pixels."""

DISTINCT_IMAGES_PER_CAMERA = 4
"""Different noise images per camera, repeated over the frames."""

RSS_SAMPLE_INTERVAL_S = 0.05
"""Seconds between two reads of the server's VmRSS."""

SERVER_START_TIMEOUT_S = 60.0
UPLOAD_READ_TIMEOUT_S = 3600.0
"""Seconds the client waits for the 201 after the last byte (unpack and validation)."""

GET_TIMEOUT_S = 30.0

MB = 1e6
MIB = 1024**2


# ---------------------------------------------------------------------- the bundle
def write_noise_bundle(
    zip_path: Path, size_bytes: int, cameras: int, width: int, height: int, seed: int = 0
) -> tuple[int, int]:
    """A zip (ZIP_STORED) of a bundle: calibration.json and cameras/<cam>/<frame>.png of
    random noise, about ``size_bytes`` in all, written entry by entry. Returns
    (frames, bytes of the file)."""
    rng = np.random.default_rng(seed)
    cal = synthetic_ring(cameras, width, height, seed=seed)
    images = {
        cam: [
            cv2.imencode(".png", rng.integers(0, 256, (height, width, 3), dtype=np.uint8))[
                1
            ].tobytes()
            for _ in range(DISTINCT_IMAGES_PER_CAMERA)
        ]
        for cam in cal.names
    }
    per_frame = sum(len(v[0]) for v in images.values())
    frames = max(1, round(size_bytes / per_frame))
    with tempfile.TemporaryDirectory() as tmp:
        cal_path = write_calibration_json(cal, Path(tmp) / "calibration.json")
        with zipfile.ZipFile(zip_path, "w", zipfile.ZIP_STORED) as zf:
            zf.write(cal_path, "calibration.json")
            for f in range(frames):
                for cam in cal.names:
                    blob = images[cam][f % DISTINCT_IMAGES_PER_CAMERA]
                    zf.writestr(f"cameras/{cam}/{f:06d}.png", blob)
    return frames, zip_path.stat().st_size


# ---------------------------------------------------------------------- the server
def start_server(data_dir: Path, log_path: Path) -> tuple[subprocess.Popen, str]:
    """``python -m server`` on a free port with the data dir's embedded Redis."""
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("TROUPE_")}
    env.pop("REDIS_URL", None)
    env.update(TROUPE_DATA_DIR=str(data_dir), PYTHONPATH=str(REPO_ROOT))
    with open(log_path, "ab") as log:
        process = subprocess.Popen(
            [sys.executable, "-m", "server", "--host", "127.0.0.1", "--port", str(port)],
            cwd=REPO_ROOT,
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + SERVER_START_TIMEOUT_S
    while True:
        if process.poll() is not None:
            raise RuntimeError(f"server exited:\n{log_path.read_text()}")
        try:
            if httpx.get(f"{url}/healthz", timeout=1.0).status_code == 200:
                return process, url
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline:
            process.kill()
            raise RuntimeError(f"server did not start:\n{log_path.read_text()}")
        time.sleep(0.1)


def stop_server(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def vm_rss_bytes(pid: int) -> int | None:
    """Resident set size of process ``pid`` (/proc/<pid>/status VmRSS), bytes; None if gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


@dataclass
class RssSampler:
    """Samples VmRSS of ``pid`` every RSS_SAMPLE_INTERVAL_S in a thread."""

    pid: int
    samples: list[tuple[float, int]] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)

    def __enter__(self) -> RssSampler:
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._stop.is_set():
            rss = vm_rss_bytes(self.pid)
            if rss is not None:
                self.samples.append((time.monotonic(), rss))
            self._stop.wait(RSS_SAMPLE_INTERVAL_S)

    def peak(self, start: float = -np.inf, end: float = np.inf) -> int:
        values = [r for t, r in self.samples if start <= t <= end]
        return max(values) if values else 0


# ---------------------------------------------------------------------- (1) upload
@dataclass
class UploadResult:
    sequence_id: str
    bytes_sent: int
    body_s: float
    total_s: float
    rss_before: int
    rss_peak_body: int
    rss_peak_total: int
    rss_after: int


def bench_upload(url: str, key: str, zip_path: Path, pid: int) -> UploadResult:
    sent = 0
    first = last = 0.0

    def on_bytes(n: int) -> None:
        nonlocal sent, first, last
        if sent == 0:
            first = time.monotonic()
        sent += n
        last = time.monotonic()

    timeouts = Timeouts(read=UPLOAD_READ_TIMEOUT_S)
    rss_before = vm_rss_bytes(pid) or 0
    with RssSampler(pid) as sampler, TroupeClient(url, key, timeouts=timeouts) as client:
        start = time.monotonic()
        seq = client.upload_sequence(zip_path, name="bench", on_bytes=on_bytes)
        done = time.monotonic()
        time.sleep(5 * RSS_SAMPLE_INTERVAL_S)
    return UploadResult(
        sequence_id=seq.id,
        bytes_sent=sent,
        body_s=last - first,
        total_s=done - start,
        rss_before=rss_before,
        rss_peak_body=sampler.peak(first, last),
        rss_peak_total=sampler.peak(),
        rss_after=vm_rss_bytes(pid) or 0,
    )


# ---------------------------------------------------------------------- (2) GET latency
async def _one_client(url: str, key: str, path: str, n: int, out: list[float], errors: list[str]):
    async with httpx.AsyncClient(
        base_url=url, headers={"X-API-Key": key}, timeout=GET_TIMEOUT_S
    ) as client:
        await client.get(path)  # warm-up: the connection is opened here, not timed
        for _ in range(n):
            t0 = time.perf_counter()
            try:
                response = await client.get(path)
            except httpx.HTTPError as exc:
                errors.append(type(exc).__name__)
                continue
            dt = time.perf_counter() - t0
            if response.status_code == 200:
                out.append(dt)
            else:
                errors.append(str(response.status_code))


async def _latency(url: str, key: str, path: str, clients: int, n: int):
    latencies: list[float] = []
    errors: list[str] = []
    t0 = time.perf_counter()
    await asyncio.gather(
        *(_one_client(url, key, path, n, latencies, errors) for _ in range(clients))
    )
    return latencies, errors, time.perf_counter() - t0


def bench_get_job(url: str, key: str, job_id: str, clients: int, n: int):
    return asyncio.run(_latency(url, key, f"/v1/jobs/{job_id}", clients, n))


# ---------------------------------------------------------------------- main
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size-gb", type=float, default=DEFAULT_SIZE_GB)
    ap.add_argument("--clients", type=int, default=DEFAULT_CLIENTS)
    ap.add_argument("--requests", type=int, default=DEFAULT_REQUESTS_PER_CLIENT)
    ap.add_argument("--cameras", type=int, default=DEFAULT_CAMERAS)
    ap.add_argument("--width", type=int, default=DEFAULT_WIDTH)
    ap.add_argument("--height", type=int, default=DEFAULT_HEIGHT)
    ap.add_argument("--tmp", type=Path, default=None, help="folder for the bundle and data dir")
    args, _ = ap.parse_known_args()

    with tempfile.TemporaryDirectory(dir=args.tmp) as tmp_name:
        tmp = Path(tmp_name)
        t0 = time.monotonic()
        zip_path = tmp / "bundle.zip"
        frames, size = write_noise_bundle(
            zip_path, int(args.size_gb * 1e9), args.cameras, args.width, args.height
        )
        gen_s = time.monotonic() - t0
        print(
            f"bundle: {args.cameras} cameras x {frames} frames of {args.width}x{args.height}"
            f" noise PNG, {size / MB:.0f} MB zip, written in {gen_s:.1f} s"
        )

        data_dir = tmp / "data"
        process, url = start_server(data_dir, tmp / "server.log")
        try:
            key = create_key(DataLayout(data_dir).keys_file, "bench")[1]
            up = bench_upload(url, key, zip_path, process.pid)
            print("\nupload over loopback (server: python -m server, one uvicorn process)")
            print(
                f"{'MB':>8} {'body s':>8} {'body MB/s':>10} {'to 201 s':>9} {'MB/s':>7}"
                f" {'RSS before MiB':>15} {'peak (body)':>12} {'peak (all)':>11} {'after':>7}"
            )
            print(
                f"{up.bytes_sent / MB:>8.0f} {up.body_s:>8.1f} {up.bytes_sent / MB / up.body_s:>10.0f}"
                f" {up.total_s:>9.1f} {up.bytes_sent / MB / up.total_s:>7.0f}"
                f" {up.rss_before / MIB:>15.0f} {up.rss_peak_body / MIB:>12.0f}"
                f" {up.rss_peak_total / MIB:>11.0f} {up.rss_after / MIB:>7.0f}"
            )

            with httpx.Client(base_url=url, headers={"X-API-Key": key}, timeout=60.0) as http:
                response = http.post(
                    "/v1/jobs",
                    json={"sequence_id": up.sequence_id, "options": {"pipeline": "foreground"}},
                )
                response.raise_for_status()
                job_id = response.json()["id"]
            latencies, errors, wall = bench_get_job(url, key, job_id, args.clients, args.requests)
            ms = np.array(latencies) * 1e3
            total = len(latencies) + len(errors)
            print(f"\nGET /v1/jobs/{{id}}: {args.clients} concurrent clients x {args.requests}")
            print(
                f"{'requests':>9} {'errors':>7} {'req/s':>7} {'p50 ms':>7} {'p90 ms':>7}"
                f" {'p99 ms':>7} {'max ms':>7}"
            )
            if len(ms):
                p50, p90, p99 = np.percentile(ms, [50, 90, 99])
                print(
                    f"{total:>9} {len(errors):>7} {total / wall:>7.0f} {p50:>7.1f} {p90:>7.1f}"
                    f" {p99:>7.1f} {ms.max():>7.1f}"
                )
            if errors:
                print("errors:", statistics.multimode(errors), len(errors))
        finally:
            stop_server(process)


if __name__ == "__main__":
    main()
