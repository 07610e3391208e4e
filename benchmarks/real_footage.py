"""Benchmark: real footage end to end through the HTTP service, with mask IoU.

Run: .venv/bin/python benchmarks/real_footage.py [--frames N] [--persons auto|N]
     [--data DIR] [--work DIR] [--docs DIR] [--overlay-frames 0,50,99]
Writes ``docs/REAL_FOOTAGE.md`` and overlays ``docs/real_footage/<cam>_f<frame>.png``; prints
the tables; asserts nothing.

The footage is Pose2Sim's Demo_MultiPerson (``tests/data``, BSD 3-Clause, read in place): four
1088 x 1920 portrait videos of 100 frames, a Qualisys calibration, no background plate, no
ground truth. The script

1. starts the service the way ``make run`` does (``troupe serve --workers 1`` in a subprocess:
   uvicorn, an embedded Redis on a free port, one queue worker) on a fresh data dir;
2. uploads the calibration (``POST /v1/calibrations``, the .qca.txt as it is), then the four
   videos as a bare multipart upload (``<cam>.mp4`` parts; with ``--frames N`` below 100 the
   first N frames of each video as ``<cam>/<frame>.png`` parts instead, decoded here, lossless),
   submits a job with ``persons: auto`` (or N; found, sized and posed from frame 0), waits
   with progress and downloads every result (tracks.json, surfaces.npz, result.glb, label
   maps, ...), then opens the job in the service's web viewer (Playwright driving Debian's
   Chromium, ``viewer_screenshots``) for two screenshots;
3. per camera and frame, projects the tracked surface of every person (surfaces.npz vertices,
   result.glb triangles, the calibration's lens model) and fills its triangles: the union of
   the persons is compared with the foreground the tracker used (``worker.vision.foreground``
   with the job's silhouette settings from tracks.json: without a plate, the union of the
   persons' learned masks). IoU, precision (mesh pixels on the foreground) and recall
   (foreground pixels covered) per view; per person, the IoU of his projected mesh with his
   region of the job's label maps (``labels/<cam>/<frame>.png``) and with his own learned
   mask, identity swaps against the learned masks, and tracks.json's landmark errors;
4. at the overlay frames, the same scores for the strict visual hull of that foreground
   (``hull_bound``): what a surface that every view agrees on could reach.

Everything is measured on the service's own outputs; nothing is compared with ground truth
(there is none).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pygltflib
from PIL import Image

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from client.client import TroupeClient  # noqa: E402
from server.auth import create_key  # noqa: E402
from worker.cli.demo import _free_port, _start_service, _stop, _wait_healthy  # noqa: E402
from worker.jobs.layout import DataLayout  # noqa: E402
from worker.vision.bundle import Bundle, load_bundle  # noqa: E402
from worker.vision.calibration import read_calibration  # noqa: E402
from worker.vision.cameras import Camera  # noqa: E402
from worker.vision.foreground.settings import SilhouetteSettings  # noqa: E402

DEFAULT_DATA = REPO_ROOT / "tests/data/perfanalytics__pose2sim/Pose2Sim/Demo_MultiPerson"
"""Committed with the repository (its licence: tests/data/SOURCES.md)."""
CALIBRATION_NAME = "calibration/Calib.qca.txt"
VIDEOS_DIR = "videos"

DEFAULT_PERSONS: int | str = "auto"
"""Persons the job asks for: "auto" (found and counted in frame 0; the demo shows a man
walking and a woman standing) or a count."""

JOB_TIMEOUT_S = 6 * 3600.0
"""Longest wait for the job, seconds."""

POLL_S = 2.0
"""Seconds between two progress polls."""

OVERLAY_WIDTH_PX = 540
"""Width of the overlay PNGs, pixels (the 1088 px frames downscaled)."""

OVERLAY_COLOURS = 256
"""Palette size of the overlay PNGs (quantised to keep them under ~300 KB)."""

MASK_OUTLINE_RGB = (255, 255, 255)
PERSON_RGB = ((255, 64, 64), (64, 160, 255), (64, 220, 64), (255, 200, 0))
"""Overlay colours: the foreground outline, then person 1, 2, ... (fill and outline)."""

FILL_ALPHA = 0.35
"""Opacity of a person's mesh fill in the overlays."""

STATS_FILE = "stats.json"
"""The per-frame scores of every view, in the --work folder (``ViewStats`` as JSON)."""
RUN_FILE = "run.json"
"""What the service run recorded in the work folder (timings, job, frames, command)."""

SUBPIXEL_BITS = 4
"""Fractional bits of the triangle vertices handed to cv2.fillPoly (1/16 px)."""

CHROMIUM = "/usr/bin/chromium"
"""Debian's Chromium, driven by Playwright for the viewer screenshots (never downloaded)."""

VIEWER_VIEWPORT = {"width": 1280, "height": 800}
VIEWER_TIMEOUT_MS = 120_000
"""Milliseconds the viewer may take to load the job's results (100 frames of 4 views)."""

VIEWER_CAMERA = "cam02"
"""The camera view of the viewer screenshot (the one that shows both performers whole)."""


# ---------------------------------------------------------------------- inputs
def prepare_inputs(data: Path, frames: int | None, work: Path) -> tuple[list[Path], Path, int]:
    """The files to upload and a local bundle folder of the same frames (for the masks).

    Returns (files, bundle folder, frame count). All frames: the videos themselves (linked
    into ``work/bundle/cameras/``). ``frames`` below the video length: the first ``frames``
    frames of each video decoded (OpenCV, as the server does) and written as PNG.
    """
    videos = sorted((data / VIDEOS_DIR).glob("*.mp4"))
    if not videos:
        raise SystemExit(f"{data / VIDEOS_DIR}: no .mp4 videos")
    bundle = work / "bundle"
    cameras = bundle / "cameras"
    cameras.mkdir(parents=True)
    length = min(int(cv2.VideoCapture(str(v)).get(cv2.CAP_PROP_FRAME_COUNT)) for v in videos)
    if frames is None or frames >= length:
        for video in videos:
            (cameras / video.name).symlink_to(video.resolve())
        return videos, bundle, length
    files = []
    for video in videos:
        folder = cameras / video.stem
        folder.mkdir()
        capture = cv2.VideoCapture(str(video))
        for i in range(frames):
            ok, bgr = capture.read()
            if not ok:
                raise SystemExit(f"{video}: frame {i} does not decode")
            path = folder / f"{i:06d}.png"
            cv2.imwrite(str(path), bgr)
            files.append(path)
        capture.release()
    return files, bundle, frames


# ---------------------------------------------------------------------- the service run
@dataclass
class ServiceRun:
    job_id: str
    state: str
    error: str | None
    results: Path
    upload_s: float
    initialising_s: float
    tracking_s: float
    download_s: float
    sequence_warnings: list[str]
    persons: int | str = DEFAULT_PERSONS
    job_warnings: list[str] = field(default_factory=list)
    viewer: list[str] = field(default_factory=list)
    """Viewer screenshots taken while the service ran (paths), or one line saying why not."""


def run_service(
    files: list[Path], calibration: Path, persons: int | str, options: dict, work: Path
) -> ServiceRun:
    """Start the service, upload, track, download (module docstring, step 2)."""
    data = work / "data"
    data.mkdir()
    key = create_key(DataLayout(data).keys_file, "real-footage")[1]
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    log = work / "service.log"
    service = _start_service(data, port, log)
    try:
        _wait_healthy(url, service, log)
        print(f"service: {url} (embedded Redis, 1 worker; log {log})", flush=True)
        with TroupeClient(url, key) as client:
            t0 = time.monotonic()
            cal = client.upload_calibration(calibration)
            seq = client.upload_sequence(files, name="Demo_MultiPerson", calibration_id=cal.id)
            upload_s = time.monotonic() - t0
            print(
                f"uploaded {len(files)} files in {upload_s:.1f} s: sequence {seq.id}, "
                f"{len(seq.cameras)} cameras x {seq.n_frames} frames, calibration {cal.id}",
                flush=True,
            )
            job = client.submit(seq.id, calibration_id=cal.id, persons=persons, options=options)
            stages: dict[str, float] = {}
            last = [""]

            def update(j) -> None:
                if j.progress is None:
                    return
                p = j.progress
                stages.setdefault(p.stage, time.monotonic())
                line = f"{p.stage} {p.frame}/{p.n_frames}"
                if line != last[0]:
                    eta = f", ETA {p.eta_s:.0f} s" if p.eta_s is not None else ""
                    print(f"  [{p.elapsed_s:7.1f} s] {line}{eta}", flush=True)
                    last[0] = line

            started = time.monotonic()
            done = client.wait(job.id, timeout_s=JOB_TIMEOUT_S, poll_s=POLL_S, on_update=update)
            finished = time.monotonic()
            track_start = stages.get("tracking", finished)
            init_start = stages.get("initialising", started)
            print(f"job {job.id}: {done.state.value} {done.error or ''}", flush=True)
            results = work / "results"
            t1 = time.monotonic()
            if done.state.value == "succeeded":
                client.download_all(job.id, results)
            download_s = time.monotonic() - t1
            viewer = (
                viewer_screenshots(url, job.id, key, seq.n_frames // 2, work / "viewer")
                if done.state.value == "succeeded"
                else []
            )
    finally:
        _stop(service)
    return ServiceRun(
        persons=persons,
        job_id=job.id,
        state=done.state.value,
        error=done.error,
        results=results,
        upload_s=upload_s,
        initialising_s=track_start - init_start,
        tracking_s=finished - track_start,
        download_s=download_s,
        sequence_warnings=list(seq.warnings),
        job_warnings=list(done.warnings),
        viewer=viewer,
    )


def viewer_screenshots(url: str, job_id: str, key: str, frame: int, out: Path) -> list[str]:
    """Open the job in the service's web viewer (Playwright driving Debian's Chromium) and
    save two screenshots: the orbit view at frame 0 and VIEWER_CAMERA's view (footage, labels,
    meshes, skeletons) at ``frame``. Returns their paths, or one line saying why none were
    taken (no Chromium or playwright; the page reported an error)."""
    if not Path(CHROMIUM).is_file():
        return [f"no viewer screenshots: {CHROMIUM} is not installed"]
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return ["no viewer screenshots: the playwright package is not installed"]
    out.mkdir(parents=True, exist_ok=True)
    problems: list[str] = []
    shots = [out / "viewer_orbit.png", out / f"viewer_{VIEWER_CAMERA}_f{frame:06d}.png"]
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--headless", "--no-sandbox"])
        try:
            page = browser.new_page(viewport=VIEWER_VIEWPORT)
            page.on("pageerror", lambda e: problems.append(str(e)))
            page.goto(f"{url}/viewer/{job_id}#key={key}")
            page.wait_for_selector("body[data-state='ready']", timeout=VIEWER_TIMEOUT_MS)
            page.screenshot(path=str(shots[0]))
            # The frame first, then the camera: the only images loaded are that frame's.
            page.locator("#timeline").fill(str(frame))
            page.wait_for_selector(f"body[data-frame='{frame}']", timeout=VIEWER_TIMEOUT_MS)
            page.select_option("#view-select", VIEWER_CAMERA)
            page.wait_for_selector(
                f"body[data-images^='{VIEWER_CAMERA}/']", timeout=VIEWER_TIMEOUT_MS
            )
            page.screenshot(path=str(shots[1]))
        except Exception as exc:  # a benchmark reports what went wrong and goes on
            problems.append(f"{type(exc).__name__}: {exc}")
        finally:
            browser.close()
    if problems:
        return ["no viewer screenshots: " + "; ".join(problems)]
    print(f"viewer screenshots: {', '.join(str(s) for s in shots)}", flush=True)
    return [str(s) for s in shots]


# ---------------------------------------------------------------------- projection
def result_faces(glb: Path) -> dict[str, np.ndarray]:
    """{person id: (T, 3) int64 triangle vertex indices} of the meshes of a result.glb (one
    mesh per person, named by the person id; the vertex order of surfaces.npz)."""
    gltf = pygltflib.GLTF2().load(str(glb))
    blob = gltf.binary_blob()
    dtypes = {5121: "<u1", 5123: "<u2", 5125: "<u4"}
    faces = {}
    for mesh in gltf.meshes:
        acc = gltf.accessors[mesh.primitives[0].indices]
        view = gltf.bufferViews[acc.bufferView]
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        idx = np.frombuffer(blob, dtype=dtypes[acc.componentType], count=acc.count, offset=start)
        faces[mesh.name] = idx.reshape(-1, 3).astype(np.int64)
    return faces


def mesh_mask(camera: Camera, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Pixels covered by the projected triangles (lens distortion included).

    vertices: (V, 3) float, metres, world; faces: (T, 3) int. Returns (H, W) bool.
    Triangles with a vertex behind the camera are left out.
    """
    pixels, depth = camera.project_with_depth(np.asarray(vertices, np.float64))
    keep = (depth[faces] > 0).all(axis=1)
    tris = np.round(pixels[faces[keep]] * (1 << SUBPIXEL_BITS)).astype(np.int32)
    out = np.zeros((camera.height, camera.width), np.uint8)
    # One call per triangle: cv2.fillPoly on all of them at once fills by parity, so where
    # the front and back of the body overlap the triangles cancel out and leave holes.
    for tri in tris:
        cv2.fillConvexPoly(out, tri, 1, lineType=cv2.LINE_8, shift=SUBPIXEL_BITS)
    return out.astype(bool)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """|a & b| / |a | b| of two (H, W) bool masks; 1.0 when both are empty."""
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


# ---------------------------------------------------------------------- evaluation
@dataclass
class ViewStats:
    """Per frame values of one camera."""

    iou: list[float]
    precision: list[float]
    recall: list[float]
    person_iou: dict[str, list[float]]
    person_on_foreground: dict[str, list[float]]
    person_own_mask_iou: dict[str, list[float]] = field(default_factory=dict)
    """IoU of each person's projected mesh with the learned mask paired with him (Hungarian
    pairing of meshes and masks on IoU; 0 where he got none), learned frames only."""
    swaps: int = 0
    """Frames where a person's paired learned mask continues another person's mask of the
    previous frame (``identity_swaps``)."""
    swap_frames: list[int] = field(default_factory=list)
    """Those frames' indices."""


def silhouette_settings(tracks: dict) -> SilhouetteSettings:
    """The job's foreground settings (tracks.json ``settings.silhouettes``)."""
    recorded = (tracks.get("settings") or {}).get("silhouettes")
    return SilhouetteSettings.model_validate(recorded) if recorded else SilhouetteSettings()


#: A learned mask continues one of the previous frame's masks when their IoU is at least this.
MIN_CONTINUITY_IOU = 0.3


def pair_masks(meshes: dict[str, np.ndarray], masks: list[np.ndarray]) -> dict[str, int]:
    """Person id -> index of the learned mask paired with his projected mesh (Hungarian on
    IoU; persons paired with a mask they do not overlap get none)."""
    from scipy.optimize import linear_sum_assignment

    pids = list(meshes)
    if not pids or not masks:
        return {}
    overlap = np.array([[iou(meshes[p], m) for m in masks] for p in pids])
    rows, cols = linear_sum_assignment(-overlap)
    return {pids[r]: int(c) for r, c in zip(rows, cols, strict=True) if overlap[r, c] > 0}


def identity_swaps(
    previous: tuple[dict[str, int], list[np.ndarray]] | None,
    current: tuple[dict[str, int], list[np.ndarray]],
) -> bool:
    """Whether a person's mask at this frame continues (IoU >= MIN_CONTINUITY_IOU, the best
    such) the mask another person was paired with at the previous frame: the two persons'
    identities exchanged there. previous, current: (pairing, masks) of one view."""
    if previous is None:
        return False
    before, old = previous
    now, new = current
    owner = {k: p for p, k in before.items()}
    for pid, k in now.items():
        scores = [iou(new[k], m) for m in old]
        if not scores or max(scores) < MIN_CONTINUITY_IOU:
            continue
        was = owner.get(int(np.argmax(scores)))
        if was is not None and was != pid:
            return True
    return False


def evaluate(
    bundle: Bundle, results: Path, overlay_frames: list[int], overlay_dir: Path
) -> tuple[dict[str, ViewStats], list[str], list[Path]]:
    """IoU tables and overlays (module docstring, step 3). Returns (stats per camera,
    person ids, overlay paths)."""
    from worker.vision.foreground import Foreground
    from worker.vision.learned.joint_map import landmark_joints
    from worker.vision.tracking.sequence import expected_rois

    tracks = json.loads((results / "tracks.json").read_text())
    settings = silhouette_settings(tracks)
    foreground = Foreground(bundle, settings)
    with np.load(results / "surfaces.npz") as npz:
        surfaces = {k: npz[k] for k in npz.files}
    faces = result_faces(results / "result.glb")
    pids = sorted(surfaces)
    names = {p: tracks["persons"][p]["joint_names"] for p in pids}  # "joints" is keyed by name
    n = min(s.shape[0] for s in surfaces.values())
    stats = {
        cam: ViewStats([], [], [], {p: [] for p in pids}, {p: [] for p in pids})
        for cam in bundle.cameras
    }
    for s in stats.values():
        s.person_own_mask_iou = {p: [] for p in pids}
    overlays = []
    previous: dict[str, tuple[dict[str, int], list[np.ndarray]] | None] = {
        cam: None for cam in bundle.cameras
    }
    for i in range(n):  # frames outermost: the learned stage runs once per frame
        if i > 0:  # where the tracker had the stage look for persons it lost (as the job did)
            before = tracks["frames"][i - 1]["persons"]
            joints = {p: np.array([before[p]["joints"][n] for n in names[p]]) for p in pids}
            paired = {p: set(before[p].get("keypoint_errors_px", {})) for p in pids}
            maps = {p: landmark_joints(names[p]) for p in pids}
            foreground.expect(i, expected_rois(bundle.calibration.cameras, joints, paired, maps))
        evidence = foreground.learned_evidence(i)
        for cam in bundle.cameras:
            camera = bundle.calibration.camera(cam)
            image = bundle.image(cam, i)
            fg = foreground.camera(cam, i)
            meshes = {p: mesh_mask(camera, surfaces[p][i], faces[p]) for p in pids}
            union = np.logical_or.reduce(list(meshes.values()))
            s = stats[cam]
            inter = np.count_nonzero(union & fg)
            s.iou.append(iou(union, fg))
            s.precision.append(inter / max(1, np.count_nonzero(union)))
            s.recall.append(inter / max(1, np.count_nonzero(fg)))
            label_path = results / "labels" / cam / f"{bundle.frames[i]}.png"
            labels = cv2.imread(str(label_path), cv2.IMREAD_GRAYSCALE)
            for k, p in enumerate(tracks["persons"]):
                if p not in meshes:
                    continue
                if labels is not None:
                    s.person_iou[p].append(iou(meshes[p], labels == k + 1))
                on = np.count_nonzero(meshes[p] & fg) / max(1, np.count_nonzero(meshes[p]))
                s.person_on_foreground[p].append(on)
            if evidence is not None:
                masks = [e.mask > 0.5 for e in evidence.found(cam).values()]
                pairing = pair_masks(meshes, masks)
                for p in pids:
                    k = pairing.get(p)
                    s.person_own_mask_iou[p].append(
                        iou(meshes[p], masks[k]) if k is not None else 0.0
                    )
                if identity_swaps(previous[cam], (pairing, masks)):
                    s.swaps += 1
                    s.swap_frames.append(i)
                previous[cam] = (pairing, masks)
            if i in overlay_frames:
                path = overlay_dir / f"{cam}_f{bundle.frames[i]}.png"
                write_overlay(path, image, fg, [meshes[p] for p in pids])
                overlays.append(path)
        if i % 10 == 9 or i == n - 1:
            print(f"  evaluated {i + 1}/{n} frames", flush=True)
    for cam in bundle.cameras:
        swapped = f", identity swaps at frames {stats[cam].swap_frames}" if stats[cam].swaps else ""
        print(
            f"  {cam}: mean IoU {np.mean(stats[cam].iou):.3f} over {n} frames{swapped}", flush=True
        )
    return stats, pids, overlays


#: Corners (8, 3) and triangles (12, 3) of the unit cube centred at 0, for voxel meshes.
_CUBE_CORNERS = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
_CUBE_FACES = np.array(
    [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
     [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
)  # fmt: skip


def hull_bound(bundle: Bundle, settings: SilhouetteSettings, frames: list[int]) -> list[str]:
    """Markdown rows: per view and frame, IoU / precision / recall of the projected strict
    visual hull (2 cm voxels drawn as cubes, ``visual_hull.carve`` of the same foreground)
    with that foreground. The hull is the largest shape every view's foreground agrees on, so
    its recall says how much of the foreground any surface seen by all views can explain."""
    from worker.vision.foreground import Foreground
    from worker.vision.initialisation.visual_hull import carve

    cams = list(bundle.cameras)
    rows = ["| frame | " + " | ".join(cams) + " |", "|" + " --- |" * (1 + len(cams))]
    foreground = Foreground(bundle, settings)
    for i in frames:
        fg = foreground.by_camera(i)
        hull = carve(bundle.calibration, fg)
        corners = hull.points[:, None, :] + hull.voxel_m * _CUBE_CORNERS[None]  # (N, 8, 3)
        faces = (_CUBE_FACES[None] + 8 * np.arange(len(hull.points))[:, None, None]).reshape(-1, 3)
        cells = []
        for cam in cams:
            drawn = mesh_mask(bundle.calibration.camera(cam), corners.reshape(-1, 3), faces)
            inter = np.count_nonzero(drawn & fg[cam])
            cells.append(
                f"{iou(drawn, fg[cam]):.3f} ({inter / max(1, np.count_nonzero(drawn)):.2f} / "
                f"{inter / max(1, np.count_nonzero(fg[cam])):.2f})"
            )
        rows.append(f"| {bundle.frames[i]} | " + " | ".join(cells) + " |")
    return rows


def write_overlay(
    path: Path, image: np.ndarray, foreground: np.ndarray, persons: list[np.ndarray]
) -> None:
    """The frame downscaled to OVERLAY_WIDTH_PX, each person's projected mesh filled and
    outlined in his colour, the foreground outlined in white; a palette PNG."""
    h, w = foreground.shape
    size = (OVERLAY_WIDTH_PX, round(h * OVERLAY_WIDTH_PX / w))

    def small(mask: np.ndarray) -> np.ndarray:
        return cv2.resize(mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)

    out = cv2.resize(image, size, interpolation=cv2.INTER_AREA).astype(np.float64)
    for k, mask in enumerate(persons):
        colour = np.array(PERSON_RGB[k % len(PERSON_RGB)], np.float64)
        m = small(mask).astype(bool)
        out[m] = (1 - FILL_ALPHA) * out[m] + FILL_ALPHA * colour
    out = out.round().astype(np.uint8)
    for k, mask in enumerate(persons):
        contours, _ = cv2.findContours(small(mask), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, PERSON_RGB[k % len(PERSON_RGB)], 1)
    contours, _ = cv2.findContours(small(foreground), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, MASK_OUTLINE_RGB, 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    palette = Image.fromarray(out).quantize(OVERLAY_COLOURS, dither=Image.Dither.NONE)
    palette.save(path, optimize=True)


def copy_viewer_shots(viewer: list[str], overlay_dir: Path) -> list[Path]:
    """The run's viewer screenshots as palette PNGs in ``overlay_dir`` (their paths), none
    when the run took none (``viewer`` then holds the reason)."""
    shots = []
    for name in viewer:
        source = Path(name)
        if not source.is_file():
            continue
        target = overlay_dir / source.name
        target.parent.mkdir(parents=True, exist_ok=True)
        image = Image.open(source).convert("RGB")
        image.quantize(OVERLAY_COLOURS, dither=Image.Dither.NONE).save(target, optimize=True)
        shots.append(target)
    return shots


# ---------------------------------------------------------------------- report
def machine() -> str:
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"{platform.node()}: {os.cpu_count()} cores ({model}), Python {platform.python_version()}"
    )


def table(stats: dict[str, ViewStats], pids: list[str]) -> list[str]:
    """Markdown rows: per camera mean IoU / precision / recall and per person values (with
    the learned masks: his own mask's IoU, and the identity swaps of the view)."""
    learned = any(s.person_own_mask_iou.get(p) for s in stats.values() for p in pids)
    head = "| view | mean IoU | min IoU | precision | recall |"
    head += "".join(f" {p} IoU with its label region | {p} on foreground |" for p in pids)
    if learned:
        head += "".join(f" {p} IoU with own learned mask (min) |" for p in pids)
        head += " identity swaps |"
    columns = 5 + 2 * len(pids) + ((len(pids) + 1) if learned else 0)
    rows = [head, "|" + " --- |" * columns]

    def mean(v: list[float]) -> str:
        return f"{np.mean(v):.3f}" if v else "n/a"

    def own(v: list[float]) -> str:
        return f"{np.mean(v):.3f} ({min(v):.2f})" if v else "n/a"

    all_iou: list[float] = []
    for cam, s in stats.items():
        all_iou += s.iou
        cells = [cam, mean(s.iou), f"{min(s.iou):.3f}", mean(s.precision), mean(s.recall)]
        for p in pids:
            cells += [mean(s.person_iou[p]), mean(s.person_on_foreground[p])]
        if learned:
            cells += [own(s.person_own_mask_iou[p]) for p in pids] + [str(s.swaps)]
        rows.append("| " + " | ".join(cells) + " |")
    pooled = ["**all**", f"**{np.mean(all_iou):.3f}**", f"{min(all_iou):.3f}"]
    pooled += [mean([x for s in stats.values() for x in s.precision])]
    pooled += [mean([x for s in stats.values() for x in s.recall])]
    for p in pids:
        pooled += [mean([x for s in stats.values() for x in s.person_iou[p]])]
        pooled += [mean([x for s in stats.values() for x in s.person_on_foreground[p]])]
    if learned:
        pooled += [own([x for s in stats.values() for x in s.person_own_mask_iou[p]]) for p in pids]
        pooled += [str(sum(s.swaps for s in stats.values()))]
    rows.append("| " + " | ".join(pooled) + " |")
    return rows


def keypoint_table(results: Path, pids: list[str], cameras: list[str]) -> list[str]:
    """Markdown rows: per person and view the median over the frames of tracks.json's
    landmark reprojection error, px, and in how many frames he was paired in that view."""
    tracks = json.loads((results / "tracks.json").read_text())
    rows = [
        "| person | " + " | ".join(f"{c} median px (frames)" for c in cameras) + " |",
        "|" + " --- |" * (1 + len(cameras)),
    ]
    for p in pids:
        cells = [p]
        for cam in cameras:
            v = [
                f["persons"][p]["keypoint_errors_px"][cam]
                for f in tracks["frames"]
                if cam in f["persons"].get(p, {}).get("keypoint_errors_px", {})
            ]
            cells.append(f"{np.median(v):.1f} ({len(v)})" if v else "n/a")
        rows.append("| " + " | ".join(cells) + " |")
    return rows


FRAMES_PER_BLOCK = 10
"""Frames per row of the IoU-over-time table."""


def time_table(stats: dict[str, ViewStats]) -> list[str]:
    """Markdown rows: mean IoU over the views per block of FRAMES_PER_BLOCK frames (drift)."""
    per_frame = np.mean([s.iou for s in stats.values()], axis=0)  # (F,)
    rows = ["| frames | mean IoU (all views) |", "| --- | --- |"]
    for start in range(0, per_frame.size, FRAMES_PER_BLOCK):
        block = per_frame[start : start + FRAMES_PER_BLOCK]
        rows.append(f"| {start}-{start + block.size - 1} | {block.mean():.3f} |")
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--frames", type=int, default=None, help="first N frames (default all)")
    parser.add_argument(
        "--persons",
        type=lambda v: v if v == "auto" else int(v),
        default=DEFAULT_PERSONS,
        help='"auto" (found and counted, the default) or a count',
    )
    parser.add_argument("--work", type=Path, default=None, help="keep the run here")
    parser.add_argument("--docs", type=Path, default=REPO_ROOT / "docs")
    parser.add_argument("--overlay-frames", default=None, help="e.g. 0,50,99 (default 3)")
    parser.add_argument("--options", default="{}", help="job options, JSON")
    parser.add_argument(
        "--reuse",
        type=Path,
        default=None,
        help="evaluate the run kept in this --work folder again (no service run; its "
        "timings and viewer screenshots are those recorded in WORK/run.json)",
    )
    args = parser.parse_args(argv)

    command = "benchmarks/real_footage.py " + " ".join(argv if argv is not None else sys.argv[1:])
    calibration = args.data / CALIBRATION_NAME
    t0 = time.monotonic()
    if args.reuse is not None:
        work = args.reuse
        recorded = json.loads((work / RUN_FILE).read_text())
        fields = {k: recorded[k] for k in ServiceRun.__dataclass_fields__ if k in recorded}
        run = ServiceRun(**{**fields, "results": Path(recorded["results"])})
        bundle_dir, n = work / "bundle", int(recorded["frames"])
        run_s = float(recorded["run_s"])
        command = recorded["command"] + f" (evaluated again with {command})"
    else:
        work = Path(args.work or tempfile.mkdtemp(prefix="troupe-real-"))
        if work.exists() and any(work.iterdir()):
            raise SystemExit(f"{work}: not empty")
        work.mkdir(parents=True, exist_ok=True)
        files, bundle_dir, n = prepare_inputs(args.data, args.frames, work)
        run = run_service(files, calibration, args.persons, json.loads(args.options), work)
        run_s = time.monotonic() - t0
        record = asdict(run) | {"results": str(run.results), "frames": n, "command": command}
        record["run_s"] = run_s
        (work / RUN_FILE).write_text(json.dumps(record, indent=1))
    if run.state != "succeeded":
        print(f"the job did not succeed: {run.error}; see {work / 'service.log'}")
        return 1
    overlay_frames = (
        [int(x) for x in args.overlay_frames.split(",")]
        if args.overlay_frames
        else sorted({0, n // 2, n - 1})
    )
    overlay_dir = args.docs / "real_footage"
    shutil.rmtree(overlay_dir, ignore_errors=True)
    t1 = time.monotonic()
    bundle = load_bundle(bundle_dir, read_calibration(calibration))
    stats, pids, overlays = evaluate(bundle, run.results, overlay_frames, overlay_dir)
    per_frame = {cam: asdict(v) for cam, v in stats.items()}
    (work / STATS_FILE).write_text(json.dumps(per_frame, indent=1))
    viewer_shots = copy_viewer_shots(run.viewer, overlay_dir)
    tracks = json.loads((run.results / "tracks.json").read_text())
    bound = hull_bound(bundle, silhouette_settings(tracks), overlay_frames)
    eval_s = time.monotonic() - t1
    total_s = run_s + eval_s
    rows = table(stats, pids) + [""] + keypoint_table(run.results, pids, list(bundle.cameras))
    rows += [""] + time_table(stats)
    print("\n".join(rows + [""] + bound))
    report = args.docs / "REAL_FOOTAGE.md"
    write_report(
        report, command, run, rows, bound, n, pids, overlays, viewer_shots, eval_s, total_s
    )
    print(f"wrote {report} and {len(overlays)} overlays; run kept in {work}")
    return 0


REPORT_NOTES = "<!-- notes: written by hand below this line are kept -->"


def write_report(
    path: Path,
    command: str,
    run: ServiceRun,
    rows: list[str],
    bound: list[str],
    n: int,
    pids: list[str],
    overlays: list[Path],
    viewer_shots: list[Path],
    eval_s: float,
    total_s: float,
) -> None:
    """docs/REAL_FOOTAGE.md: command, machine, timings, the table, the overlays; what follows
    REPORT_NOTES in an existing file (the observations written by hand) is kept."""
    notes = ""
    if path.is_file() and REPORT_NOTES in path.read_text():
        notes = path.read_text().split(REPORT_NOTES, 1)[1]
    seconds = (
        f"upload {run.upload_s:.1f}, initialisation {run.initialising_s:.1f}, tracking "
        f"{run.tracking_s:.1f} ({run.tracking_s / max(1, n):.1f} per frame), download "
        f"{run.download_s:.1f}, evaluation {eval_s:.1f}; {total_s:.1f} in all"
    )
    images = "\n".join(
        f"![{p.stem}](real_footage/{p.name})" for p in sorted(overlays, key=lambda p: p.name)
    )
    if viewer_shots:
        viewer = (
            f"The job in the service's web viewer (`GET /viewer/{run.job_id}`, Chromium driven by "
            f"Playwright while the service ran): the orbit view at frame 0, and camera "
            f"{VIEWER_CAMERA}'s view (footage, label map, meshes, skeletons) at frame {n // 2}.\n\n"
            + "\n".join(f"![{p.stem}](real_footage/{p.name})" for p in viewer_shots)
        )
    else:
        viewer = "; ".join(run.viewer) or "no viewer screenshots: this run predates them"
    text = f"""# Real footage: Pose2Sim Demo_MultiPerson through the service

Written by `{command}` (`.venv/bin/python` from the repository root).

- Machine: {machine()}; shared with other work, so the seconds vary.
- Footage: `tests/data/perfanalytics__pose2sim/Pose2Sim/Demo_MultiPerson`, 4 cameras,
  1088 x 1920, {n} frames, Qualisys calibration, no plate, no ground truth.
- Job: `persons: {run.persons}` (found, sized, posed from frame 0), default settings; job
  `{run.job_id}` {run.state}. Persons tracked: {", ".join(pids)}.
- Job warnings: {"; ".join(run.job_warnings) or "none"}.
- Seconds: {seconds}.

IoU of the projected tracked meshes (union of the persons, every triangle filled, lens
distortion included) with the foreground the tracker used (`worker/vision/foreground/`, the
job's silhouette settings: without a plate the union of the persons' learned masks, else
background subtraction), per view, mean over the frames. Precision: share of the mesh pixels on
the foreground; recall: share of the foreground the meshes cover. Per person: IoU of his
projected mesh with his region of the job's label maps (`labels/<cam>/<frame>.png`), his
precision against the foreground and, where the foreground is learned, the IoU with his own
learned mask (the masks paired with the persons' meshes by the Hungarian method on IoU; mean,
and the worst frame in brackets). Identity swaps: frames of a view where a person's paired mask
continues (IoU >= 0.3) the mask another person was paired with at the previous frame. Then the
landmark reprojection error of tracks.json (median over the frames, px at 1088 x 1920).

{chr(10).join(rows)}

What any surface could reach: IoU (precision / recall) of the strict visual hull of the same
foreground, projected, with that foreground, per view, at the overlay frames.

{chr(10).join(bound)}

Overlays (white: foreground outline; filled and outlined: each person's projected mesh,
{", ".join(f"{p} {c}" for p, c in zip(pids, ("red", "blue", "green", "yellow"), strict=False))}):

{images}

{viewer}

{REPORT_NOTES}{notes}"""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


if __name__ == "__main__":
    raise SystemExit(main())
