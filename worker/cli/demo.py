"""`troupe demo` / `make run`: the whole service on this machine.

1. synthesise a small two-person close-contact bundle (`troupe synth`);
2. start the HTTP service with an embedded Redis and one queue worker (``python -m server
   --workers 1``, what `troupe serve --workers 1` runs, in a subprocess) and create an API
   key;
3. upload the bundle over HTTP with the Python client, submit a job, watch it with a progress
   bar (stage, frame i of N, ETA), download the results;
4. print where everything is and ``serving the viewer at <url>; Ctrl-C to stop``, and keep
   the service up until SIGINT (Ctrl-C) or SIGTERM; with ``keep_serving=False`` (``troupe
   demo --exit``, for scripts and tests) print the viewer URL and stop at once.

Either way the service stops cleanly: its worker first, then its embedded Redis.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from worker.vision.render.colorize import colorize_persons

#: The demo's bundle: small enough to make and track in a few minutes on 2 cores.
DEMO_OPTIONS: dict[str, Any] = dict(persons=2, cameras=8, frames=8, width=320, height=320, seed=0, motion="hug")
#: Longest wait for the server to answer /healthz, seconds.
SERVER_START_TIMEOUT_S = 60.0
#: Longest wait for the demo job, seconds.
JOB_TIMEOUT_S = 1800.0
#: Longest wait for the service to stop after SIGINT (its worker finishes its frame first),
#: seconds; then its process group is killed.
SERVICE_STOP_TIMEOUT_S = 90.0


def overview_image(bundle, frame_index: int, cameras: list[str]) -> np.ndarray:
    """Two rows: the camera images and their ground-truth label maps. (2h, n*w, 3) uint8."""
    top, bottom = [], []
    for cam in cameras:
        top.append(bundle.image(cam, frame_index))
        bottom.append(colorize_persons(bundle.ground_truth_labels(cam, frame_index)))
    return np.concatenate([np.concatenate(top, axis=1), np.concatenate(bottom, axis=1)], axis=0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start_service(data: Path, port: int, log: Path) -> subprocess.Popen:
    env = dict(os.environ, TROUPE_DATA_DIR=str(data))
    env.pop("REDIS_URL", None)  # the demo always runs its own embedded Redis
    env.pop("TROUPE_REDIS_URL", None)
    command = [sys.executable, "-m", "server", "--host", "127.0.0.1", "--port", str(port)]
    with open(log, "ab") as handle:
        return subprocess.Popen(
            [*command, "--workers", "1"],  # what `troupe serve --workers 1` runs
            env=env,
            stdout=handle,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )


def _wait_healthy(url: str, process: subprocess.Popen, log: Path) -> None:
    import httpx

    deadline = time.monotonic() + SERVER_START_TIMEOUT_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"the service exited ({process.returncode}); see {log}")
        try:
            if httpx.get(f"{url}/healthz", timeout=1.0).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    raise RuntimeError(
        f"the service did not answer within {SERVER_START_TIMEOUT_S:.0f} s; see {log}"
    )


def _stop(process: subprocess.Popen) -> None:
    """SIGINT the service (it stops its worker, then its Redis) and wait for it; past
    SERVICE_STOP_TIMEOUT_S kill its process group (the service and its worker)."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=SERVICE_STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


def _interrupt(signum, frame) -> None:  # noqa: ANN001 - signal-handler signature
    raise KeyboardInterrupt


def _serve_until_interrupted(service: subprocess.Popen) -> None:
    """Wait until SIGINT / SIGTERM reaches this process, or the service exits by itself.
    SIGINT is caught here even where it came in ignored (a shell starts background jobs with
    SIGINT ignored, and Python then leaves it so): Ctrl-C is how the demo stops."""
    previous = {s: signal.signal(s, _interrupt) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        service.wait()
    except KeyboardInterrupt:
        print("stopping the service", flush=True)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def run_demo(
    out: Path,
    *,
    keep_serving: bool = True,
    frames: int = DEMO_OPTIONS["frames"],
    cameras: int = DEMO_OPTIONS["cameras"],
) -> Path:
    """Run the demo into ``out`` (see the module docstring); returns the results folder.

    keep_serving: after the job, keep the service (and the viewer) up until SIGINT / SIGTERM.
    frames, cameras: size of the synthetic bundle.
    """
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from client.client import TroupeClient
    from server.auth import create_key
    from worker.jobs.layout import DataLayout
    from worker.vision.bundle import load_bundle
    from worker.vision.synth.bundle_writer import SynthOptions, synthesize

    out = Path(out).resolve()
    bundle_dir = out / "bundle"
    options = SynthOptions(**{**DEMO_OPTIONS, "frames": frames, "cameras": cameras})
    print(synthesize(bundle_dir, options, progress=True))
    bundle = load_bundle(bundle_dir, check_images="all")
    picture = overview_image(bundle, bundle.n_frames - 1, bundle.cameras[:4])
    overview = out / "overview.png"
    cv2.imwrite(str(overview), cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))

    data = out / "data"
    data.mkdir(parents=True, exist_ok=True)
    key = create_key(DataLayout(data).keys_file, "demo")[1]
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    log = out / "service.log"
    service = _start_service(data, port, log)
    try:
        _wait_healthy(url, service, log)
        print(f"service: {url} (embedded Redis, 1 worker; log {log})")
        with TroupeClient(url, key) as client:
            seq = client.upload_sequence(bundle_dir)
            print(f"uploaded sequence {seq.id}: {len(seq.cameras)} cameras x {seq.n_frames} frames")
            job = client.submit(seq.id)
            with Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                TextColumn("{task.completed}/{task.total} frames"),
                TimeRemainingColumn(),
            ) as bar:
                task = bar.add_task("queued", total=seq.n_frames)

                def update(j) -> None:
                    if j.progress is not None:
                        bar.update(task, description=j.progress.stage, completed=j.progress.frame)

                done = client.wait(job.id, timeout_s=JOB_TIMEOUT_S, poll_s=0.5, on_update=update)
            if done.state.value != "succeeded":
                raise RuntimeError(f"job {job.id} {done.state.value}: {done.error}")
            results = out / "results"
            files = client.download_all(job.id, results)
        print(f"job {job.id} succeeded; downloaded {len(files)} files to {results}")
        print(f"bundle:   {bundle_dir}")
        print(f"overview: {overview}  (4 cameras, images above ground-truth labels)")
        print(f"tracks:   {results / 'tracks.json'}")
        glb = results / "result.glb"
        if glb.exists():
            print(f"glTF:     {glb}")
        viewer = f"{url}/viewer/{job.id}#key={key}"
        if keep_serving:
            print(f"serving the viewer at {viewer}; Ctrl-C to stop", flush=True)
            _serve_until_interrupted(service)
        else:
            print(f"viewer:   {viewer} (the service stops now: --exit)", flush=True)
    finally:
        _stop(service)
    return results
