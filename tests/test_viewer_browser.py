"""The web viewer in a real browser: Playwright driving Debian's Chromium (headless) against the
real API server (uvicorn + Redis of conftest_service) and a real job result (exports of a
synthetic bundle's ground truth written into a finished job's results folder).

Never downloads a browser: the test is skipped when /usr/bin/chromium or the playwright package
is missing, unless TROUPE_REQUIRE_BROWSER=1 (then it fails).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest_plugins = ["conftest_service"]
pytestmark = pytest.mark.browser

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
VIEWPORT = {"width": 1280, "height": 800}
#: Milliseconds the page may take to show a result / an error.
READY_TIMEOUT_MS = 30_000
#: Share of projected-mesh pixels that must lie on the camera's label mask (issue 6).
MIN_OVERLAY_FRACTION = 0.95
#: Share of stage pixels the projected persons must cover to count as "drawn" at all.
MIN_PERSON_PIXELS_FRACTION = 0.01
#: An RGB channel differing from the background by more than this counts as drawn (0..255).
PIXEL_DIFF = 24
#: Mean absolute difference (0..255) between two frames' renders for "the pose changed".
MIN_POSE_CHANGE = 0.2
#: Bundle used: persons, cameras, frames, image size (pixels).
#: Frame marked as "global optimisation ran" for p1 (the plot must show it).
GLOBAL_FRAME = 3
#: Orange of the global-optimisation ticks in the plot (plot.js GLOBAL_COLOR), RGB.
GLOBAL_RGB = (255, 166, 48)
#: Geometries the empty viewer keeps (its ground grid).
GRID_GEOMETRIES = 1
BUNDLE = dict(persons=2, cameras=4, frames=6, width=320, height=240, motion="hug")
#: Learned landmarks given to p1 in cam01 at frame 2: landmark k at (x0 + k dx, y) image px.
LANDMARK_FRAME, LANDMARK_X0, LANDMARK_DX, LANDMARK_Y = 2, 20.0, 5.0, 30.0


def _playwright():
    reason = None
    if not Path(CHROMIUM).is_file():
        reason = f"{CHROMIUM} not installed (apt-get install chromium)"
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        reason = reason or "python package playwright not installed"
        sync_playwright = None
    if reason:
        if os.environ.get("TROUPE_REQUIRE_BROWSER") == "1":
            pytest.fail(f"browser required but unavailable: {reason}")
        pytest.skip(reason)
    return sync_playwright


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Results folder of a synthetic bundle's ground truth (all exports, labels, footage)."""
    from worker.vision.bundle import load_bundle
    from worker.vision.calibration import read_calibration
    from worker.vision.export.ground_truth_tracks import ground_truth_tracks
    from worker.vision.export.label_maps import read_label_images
    from worker.vision.export.results import export_results
    from worker.vision.synth.bundle_writer import SynthOptions, synthesize

    root = tmp_path_factory.mktemp("viewer")
    bundle = root / "bundle"
    synthesize(bundle, SynthOptions(**BUNDLE))
    tracks, surfaces, templates = ground_truth_tracks(bundle)
    flagged = tracks.frames[GLOBAL_FRAME].persons["p1"]
    tracks.frames[GLOBAL_FRAME].persons["p1"] = flagged.model_copy(
        update={"global_optimisation": True, "global_dofs": 9}
    )
    marked = tracks.frames[LANDMARK_FRAME].persons["p1"]
    landmarks = [[LANDMARK_X0 + k * LANDMARK_DX, LANDMARK_Y, 1.0] for k in range(33)]
    tracks.frames[LANDMARK_FRAME].persons["p1"] = marked.model_copy(
        update={"landmarks_px": {"cam01": landmarks}}
    )
    gt = json.loads((bundle / "ground_truth" / "joints.json").read_text())
    export_results(
        root / "results",
        tracks,
        surfaces,
        templates,
        read_calibration(bundle / "calibration.json"),
        read_label_images(bundle / "ground_truth" / "labels"),
        bundle=load_bundle(bundle),
        ground_truth_joints={p: np.array(v["positions"]) for p, v in gt["persons"].items()},
    )
    (root / "results" / "bundle_labels").symlink_to(bundle / "ground_truth" / "labels")
    return root / "results"


def _put_job(live_api, api_key: str, state: str, results: Path | None, **extra) -> str:
    """A job record of ``state`` owned by ``api_key``'s owner, its results copied in."""
    import redis

    from server.storage import new_id
    from worker.jobs.store import JobRecord, JobStore, utcnow

    owner = api_key.split("_")[1]
    job_id = new_id("jobs")
    record = JobRecord(
        id=job_id, state=state, created_at=utcnow(), sequence_id="seq_test", owner=owner,
        **extra,
    )  # fmt: skip
    out = live_api.layout.results_dir(job_id)
    out.parent.mkdir(parents=True, exist_ok=True)
    if results is not None:
        shutil.copytree(results, out, ignore=shutil.ignore_patterns("bundle_labels"))
    with redis.Redis.from_url(live_api.redis_url) as r:
        r.set(JobStore.job_key(job_id), record.model_dump_json())
        r.zadd(JobStore.owner_key(owner), {job_id: record.created_at.timestamp()})
    return job_id


@pytest.fixture
def browser_page(live_api):
    sync_playwright = _playwright()
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport=VIEWPORT)
        problems: list[str] = []
        page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: problems.append(str(e)))
        yield page, problems
        browser.close()


def _png(data: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]


def _stage_shot(page) -> np.ndarray:
    return _png(page.locator("#stage").screenshot())


def _open(page, live_api, job_id: str, key: str, state: str = "ready") -> None:
    page.goto("about:blank")  # a new document even when only the fragment differs
    page.goto(f"{live_api.url}/viewer/{job_id}#key={key}")
    page.wait_for_selector(f"body[data-state='{state}']", timeout=READY_TIMEOUT_MS)


def _set_checkbox(page, selector: str, on: bool) -> None:
    page.locator(selector).set_checked(on)


def _set_frame(page, i: int) -> None:
    page.locator("#timeline").fill(str(i))
    page.wait_for_selector(f"body[data-frame='{i}']")


def test_viewer_plays_overlays_and_scrubs(live_api, api_key, exported, browser_page, artifacts):
    page, problems = browser_page
    job_id = _put_job(live_api, api_key, "succeeded", exported)
    _open(page, live_api, job_id, api_key)
    assert page.locator("#frame-count").text_content() == str(BUNDLE["frames"])
    page.screenshot(path=str(artifacts / "viewer_orbit.png"))
    plot = _png(page.locator("#plot").screenshot())
    orange = np.all(np.abs(plot.astype(int) - GLOBAL_RGB) < PIXEL_DIFF, axis=2)
    assert orange.any(), "no global-optimisation mark in the quality plot"

    # Orbit view: the persons are drawn, and scrubbing changes the pose.
    for pid in ("p1", "p2"):
        _set_checkbox(page, f"input[data-person='{pid}']", False)
    empty = _stage_shot(page)
    for pid in ("p1", "p2"):
        _set_checkbox(page, f"input[data-person='{pid}']", True)
    first = _stage_shot(page)
    drawn = (np.abs(first.astype(int) - empty.astype(int)).max(axis=2) > PIXEL_DIFF).mean()
    assert drawn > MIN_PERSON_PIXELS_FRACTION
    _set_frame(page, BUNDLE["frames"] - 1)
    last = _stage_shot(page)
    assert np.abs(last.astype(float) - first.astype(float)).mean() > MIN_POSE_CHANGE
    _set_frame(page, 0)

    # Camera view: meshes only (footage, labels, skeletons, landmarks off) vs the true label
    # mask.
    cam, frame = "cam01", 2
    page.select_option("#view-select", cam)
    _set_checkbox(page, "#show-skeleton", False)
    _set_checkbox(page, "#show-footage", False)
    _set_checkbox(page, "#show-labels", False)
    _set_checkbox(page, "#show-landmarks", False)
    _set_frame(page, frame)
    shot = _stage_shot(page)
    labels = cv2.imread(
        str(exported / "bundle_labels" / cam / f"{frame:06d}.png"), cv2.IMREAD_UNCHANGED
    )
    # The stage shows the W x H camera image scaled: sample the render at the image's pixel
    # centres (u + 0.5) * scale, where the label image was rasterised.
    H, W = labels.shape
    xs = ((np.arange(W) + 0.5) * shot.shape[1] / W).astype(int)
    ys = ((np.arange(H) + 0.5) * shot.shape[0] / H).astype(int)
    mask = labels > 0
    mesh = shot[ys][:, xs].max(axis=2) > PIXEL_DIFF  # the stage is black where nothing is drawn
    assert mesh.mean() > MIN_PERSON_PIXELS_FRACTION
    overlay = mask[mesh].mean()
    cv2.imwrite(  # BGR: blue = label mask, green = projected meshes, cyan = both
        str(artifacts / "viewer_overlay_check.png"),
        np.dstack([mask * 255, mesh * 255, np.zeros_like(mask, np.uint8)]).astype(np.uint8),
    )
    (artifacts / "viewer_overlay_check.json").write_text(
        json.dumps(
            {
                "camera": cam,
                "frame": frame,
                "mesh_pixels_on_mask": float(overlay),
                "mask_pixels_under_mesh": float(mesh[mask].mean()),
            }
        )
    )
    assert overlay >= MIN_OVERLAY_FRACTION, f"only {overlay:.3f} of mesh pixels on the mask"

    # The learned landmarks over the camera view: drawn at their image positions, nowhere else.
    assert frame == LANDMARK_FRAME
    _set_checkbox(page, "#show-mesh", False)
    bare = _stage_shot(page)
    _set_checkbox(page, "#show-landmarks", True)
    page.wait_for_selector("body[data-landmarks='33']")
    marked = (np.abs(_stage_shot(page).astype(int) - bare.astype(int)).max(axis=2)) > PIXEL_DIFF
    scale = shot.shape[1] / W
    row = int((LANDMARK_Y + 0.5) * scale)
    for k in range(33):
        assert marked[row, int((LANDMARK_X0 + k * LANDMARK_DX + 0.5) * scale)], k
    assert not marked[int(2 * LANDMARK_Y * scale) :].any()
    _set_checkbox(page, "#show-mesh", True)

    # The full camera view, as a person sees it.
    for sel in ("#show-skeleton", "#show-footage", "#show-labels"):
        _set_checkbox(page, sel, True)
    page.wait_for_selector(f"body[data-images='{cam}/{frame:06d}']")
    page.screenshot(path=str(artifacts / "viewer_camera.png"))
    # Playing moves the frame on; pausing holds it.
    page.locator("#play").click()
    # selector waits, not wait_for_function: its polling evaluates a string, which the
    # viewer's Content-Security-Policy (no 'unsafe-eval') refuses
    page.wait_for_selector(f"body:not([data-frame='{frame}'])")
    page.locator("#play").click()
    assert page.locator("#play").text_content() == "Play"

    # clear() gives back every geometry and texture load() made: loading again and clearing
    # again ends where the first clear() ended (what remains is the grid and three.js's own
    # placeholder textures).
    memory = page.evaluate(
        """async () => {
            const app = window.troupe, v = app.viewer, mem = () => ({...v.renderer.info.memory});
            const loaded = mem();
            v.clear(); v.useOrbit();
            const cleared = mem();
            await app.loadResults(); v.render();
            const reloaded = mem();
            v.clear(); v.useOrbit();
            return [loaded, cleared, reloaded, mem()];
        }"""
    )
    loaded, cleared, reloaded, cleared_again = memory
    assert cleared["geometries"] < loaded["geometries"] and reloaded == loaded, memory
    assert cleared_again == cleared and cleared["geometries"] <= GRID_GEOMETRIES, memory
    assert problems == [], problems


def test_viewer_shows_failed_and_missing_results(live_api, api_key, browser_page, artifacts):
    page, problems = browser_page
    failed = _put_job(live_api, api_key, "failed", None, error="RuntimeError: tracking lost")
    _open(page, live_api, failed, api_key, state="failed")
    assert "tracking lost" in page.locator("#error").text_content()
    page.screenshot(path=str(artifacts / "viewer_failed.png"))
    assert "key=" not in page.url  # removed from the address bar
    other = _put_job(live_api, api_key, "failed", None, error="RuntimeError: tracking lost")
    page.goto("about:blank")
    page.goto(f"{live_api.url}/viewer/{other}?key={api_key}")  # the fragment only, never a query
    page.wait_for_selector("body[data-state='error']", timeout=READY_TIMEOUT_MS)
    assert "No API key" in page.locator("#error").text_content()
    missing = _put_job(live_api, api_key, "succeeded", None)
    _open(page, live_api, missing, api_key, state="error")
    assert "Result missing" in page.locator("#error").text_content()
    _open(page, live_api, missing, "trp_000000000000_wrong", state="error")
    assert (
        "Invalid" in page.locator("#error").text_content()
        or "401" in page.locator("#error").text_content()
    )
    # 404 / 401 answers are logged by Chromium as failed resource loads, nothing else.
    assert all("Failed to load resource" in p for p in problems), problems


def test_viewer_shows_progress_of_running_job(live_api, api_key, exported, browser_page):
    from api.progress import Progress
    from worker.jobs.store import JobStore

    page, problems = browser_page
    job_id = _put_job(live_api, api_key, "running", None)
    labels = live_api.layout.results_dir(job_id) / "label_maps" / "cam00"
    labels.mkdir(parents=True)
    for name in ("000000.png", "000001.png"):
        shutil.copyfile(exported / "label_maps" / "cam00" / name, labels / name)
    import redis

    with redis.Redis.from_url(live_api.redis_url) as r:
        JobStore(r).write_progress(
            job_id, Progress(stage="tracking", frame=2, n_frames=BUNDLE["frames"])
        )
    _open(page, live_api, job_id, api_key, state="running")
    page.wait_for_selector("#progress-text:has-text('so far')")
    text = page.locator("#progress-text").text_content()
    assert f"frame 2 of {BUNDLE['frames']}" in text and "2 frame(s)" in text
    assert problems == [], problems


def test_viewer_static_files_are_confined(live_api):
    import httpx

    with httpx.Client(base_url=live_api.url) as client:
        assert client.get("/viewer/app/src/app.js").status_code == 200
        assert client.get("/viewer/three/build/three.module.js").status_code == 200
        assert client.get("/viewer/app/../../../pyproject.toml").status_code == 404
        assert client.get("/viewer/three/package.json").status_code == 404
        assert client.get("/viewer/app/index.html").status_code == 404


#: Size of the demo's bundle in the demo test (the demo's default is 8 x 8).
DEMO_FRAMES, DEMO_CAMERAS = 3, 4
#: Seconds the demo may take to synthesise, track and print its viewer URL (2 loaded cores).
DEMO_READY_TIMEOUT_S = 600.0
#: Seconds the demo may take to stop after SIGINT (the worker, then Redis).
DEMO_STOP_TIMEOUT_S = 120.0
#: Seconds processes of the demo may take to disappear from /proc after it exited.
ORPHAN_GRACE_S = 5.0


def _demo_processes(data_dir: Path, redis_port: int | None) -> list[str]:
    """'pid cmdline' of every process still working for the demo: any whose environment
    names ``data_dir`` (service, worker) and the redis-server on ``redis_port``."""
    found = []
    marker = f"TROUPE_DATA_DIR={data_dir}".encode()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            title = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            environ = (entry / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        redis_here = redis_port is not None and f"127.0.0.1:{redis_port}" in title.split()
        if marker in environ or ("redis-server" in title and redis_here):
            found.append(f"{entry.name} {title.strip()}")
    return found


def _troupe_command(repo: Path) -> list[str]:
    """The `troupe` command of the tree under test: its console-script target, as
    pyproject.toml declares it, run by this interpreter (an installed script may belong to
    another checkout)."""
    import sys
    import tomllib

    target = tomllib.loads((repo / "pyproject.toml").read_text())["project"]["scripts"]["troupe"]
    module, attr = target.split(":")
    code = f"import sys; sys.argv[0] = 'troupe'; from {module} import {attr} as app; app()"
    return [sys.executable, "-c", code]


@pytest.mark.slow
def test_demo_serves_a_working_viewer(tmp_path: Path, artifacts: Path) -> None:
    """`troupe demo` keeps the service up after its job and prints the viewer's URL; the page
    loads in Chromium with the persons drawn; SIGINT stops everything, no process left."""
    import queue
    import re
    import subprocess
    import threading
    import time

    sync_playwright = _playwright()
    from worker.jobs.embedded_redis import recorded_port

    repo = Path(__file__).resolve().parents[1]
    out = tmp_path / "demo"
    env = {k: v for k, v in os.environ.items() if not k.startswith("TROUPE_")}
    env["PYTHONPATH"] = str(repo)
    demo = subprocess.Popen(
        [*_troupe_command(repo), "demo", "--out", str(out),
         "--frames", str(DEMO_FRAMES), "--cameras", str(DEMO_CAMERAS)],
        cwd=repo, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True,
    )  # fmt: skip
    lines: queue.Queue[str | None] = queue.Queue()

    def read() -> None:
        for line in demo.stdout:  # type: ignore[union-attr]
            lines.put(line)
        lines.put(None)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    output: list[str] = []
    url = None
    deadline = time.monotonic() + DEMO_READY_TIMEOUT_S
    try:
        while url is None and time.monotonic() < deadline:
            try:
                line = lines.get(timeout=1.0)
            except queue.Empty:
                continue
            if line is None:
                break
            output.append(line)
            match = re.search(r"serving the viewer at (\S+); Ctrl-C to stop", line)
            url = match.group(1) if match else None
        assert url is not None, "".join(output)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport=VIEWPORT)
            problems: list[str] = []
            page.on("pageerror", lambda e: problems.append(str(e)))
            page.goto(url)
            page.wait_for_selector("body[data-state='ready']", timeout=READY_TIMEOUT_MS)
            assert page.locator("#frame-count").text_content() == str(DEMO_FRAMES)
            persons = page.locator("input[data-person]")
            assert persons.count() == 2
            first = _stage_shot(page)
            for i in range(persons.count()):
                persons.nth(i).set_checked(False)
            empty = _stage_shot(page)
            page.screenshot(path=str(artifacts / "demo_viewer_empty.png"))
            for i in range(persons.count()):
                persons.nth(i).set_checked(True)
            page.screenshot(path=str(artifacts / "demo_viewer.png"))
            browser.close()
        drawn = (np.abs(first.astype(int) - empty.astype(int)).max(axis=2) > PIXEL_DIFF).mean()
        assert drawn > MIN_PERSON_PIXELS_FRACTION, drawn
        assert problems == [], problems
        port = recorded_port(out / "data" / "redis")
        assert port is not None and _demo_processes(out / "data", port)  # all still up
        demo.send_signal(signal.SIGINT)
        code = demo.wait(timeout=DEMO_STOP_TIMEOUT_S)
    finally:
        if demo.poll() is None:
            os.killpg(demo.pid, signal.SIGKILL)
            demo.wait()
        reader.join(timeout=10.0)
        demo.stdout.close()  # type: ignore[union-attr]
    while (line := lines.get_nowait() if not lines.empty() else None) is not None:
        output.append(line)
    rest = []
    grace = time.monotonic() + ORPHAN_GRACE_S
    while time.monotonic() < grace and (rest := _demo_processes(out / "data", port)):
        time.sleep(0.1)
    assert code == 0, "".join(output)
    assert "stopping the service" in "".join(output)
    assert "Traceback" not in (out / "service.log").read_text()
    assert rest == [], rest
