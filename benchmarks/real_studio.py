"""Benchmark: first-frame initialisation on a real studio frame, with mask IoU.

Run: .venv/bin/python benchmarks/real_studio.py [--plates six|none] [--persons auto|N]
     [--options JSON] [--section NAME] [--in-process] [--data DIR] [--work DIR] [--docs DIR]
     [--reuse]
Writes its section of ``docs/REAL_STUDIO.md`` (``--section``, by default the ``--plates``
mode; the other sections and the notes below ``REPORT_NOTES`` are kept) and the overlays
``docs/real_studio/plates_<section>/<cam>_<mesh>.png``; prints the tables; asserts nothing.
``--options``: job options (JSON, as ``benchmarks/real_footage.py``'s), merged into the
default ``{"tracking": {"processes": 1}}``; e.g. ``'{"tracking": {"silhouettes": {"learned":
{"mode": "fuse"}}}}'`` or ``'{"initialisation": {"particles": 600}}'``.

The data is ``zhu-lebin__trackmesh_gui`` (``../shared/testdata``, read in place, see
SOURCES.md there): an EasyMocap calibration (``intri.yml`` 32 cameras, ``extri.yml`` 11), 11
views of one frame of one person (``train/<cam>_0001_00001.jpg``, 1923 x 1080: 3 px wider than
the 1920 x 1080 the intrinsics are estimated for) and empty-studio plates for six of those
cameras (``train/<cam>.jpg``). No masks, no 3D ground truth. The script

1. assembles a one-frame bundle in ``WORK/bundle``: the views as frame ``00001`` (the JPEG
   bytes as they are) and ``calibration.json`` converted from the EasyMocap pair by
   ``worker.vision.calibration.read_calibration``, kept to the bundle's cameras. With
   ``--plates six`` (the default) the six cameras with a plate, the plates as
   ``backgrounds/<cam>.png`` (decoded, lossless); the other five views have no background at
   all there (in a one-frame sequence the temporal background is the frame itself, so their
   subtraction would be empty and would carve the whole visual hull away). With ``--plates
   none`` every view with a calibration and no ``backgrounds/``: the default foreground
   (``LearnedMaskSettings.mode`` ``without_plate``) is then the union of the persons' learned
   masks in every view, which needs no plate;
2. records what the size check says about the 3 px: ``load_bundle`` in-process and the
   service's 422 to an upload without ``size_mismatch``;
3. initialises the persons (default ``persons: auto``): through the HTTP service (the default,
   as ``benchmarks/real_footage.py``: ``troupe serve --workers 1``, the bundle uploaded as a zip
   with ``size_mismatch=crop``, a job, its one frame tracked too) or, with ``--in-process``,
   ``worker.vision.initialisation.auto.initialise_bundle`` (the code the job's ``initialising`` stage
   calls, same default settings and seed) with ``size_mismatch="crop"``;
4. in every view projects the initialised mesh (``initialisation/templates/<pid>.glb``, posed
   at frame 0; with the service also the frame tracked from it, surfaces.npz + result.glb) with
   the calibration's lens model, fills its triangles (``real_footage.mesh_mask``) and compares
   it with the **learned mask** of the persons: the learned-evidence stage
   (``worker.vision.learned``, BlazePose's segmentation, through ``Foreground.learned_evidence``
   as ``real_footage.evaluate`` does) run on every view of the frame, the pixelwise maximum of
   the soft masks of the persons it finds (``max_soft_mask``, pose presence at least
   ``LearnedMaskSettings.min_presence``) above ``LearnedMaskSettings.threshold``: IoU,
   precision (mesh pixels on the mask) and recall (mask pixels covered), and per person the
   IoU with his own mask (``real_footage.pair_masks``). ``LEARNED_TARGET_IOU`` is the
   acceptance figure, per view, in both modes;
5. with the plates also the foreground of background subtraction against the plate
   (``worker.vision.foreground.subtraction.foreground_mask``, default ``SilhouetteSettings``):
   IoU, precision and recall; the same inside the person's cylinder (radius ``ROI_RADIUS_M``
   about the centre the finder returned, floor to stature + ``ROI_HEADROOM_M``), which leaves
   out what the plates differ in far from the person.
"""

from __future__ import annotations

import argparse
import json
import re
import shlex
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))
sys.path.insert(0, str(REPO_ROOT / "benchmarks"))

from real_footage import (  # noqa: E402
    REPORT_NOTES,
    iou,
    machine,
    mesh_mask,
    pair_masks,
    result_faces,
    write_overlay,
)

from worker.vision.bundle import Bundle, BundleError, load_bundle  # noqa: E402
from worker.vision.calibration import Calibration, read_calibration, write_calibration_json  # noqa: E402
from worker.vision.cameras import Camera  # noqa: E402
from worker.vision.foreground import Foreground  # noqa: E402
from worker.vision.foreground.learned_masks import max_soft_mask  # noqa: E402
from worker.vision.foreground.settings import LearnedMaskSettings, SilhouetteSettings  # noqa: E402
from worker.vision.foreground.subtraction import foreground_mask  # noqa: E402
from worker.vision.tracking.settings import TrackingSettings  # noqa: E402

DEFAULT_DATA = REPO_ROOT.parent / "shared/testdata/zhu-lebin__trackmesh_gui"
"""Not in the repository: its source states no licence (tests/testdata_files.py SHARED_ONLY)."""
DEFAULT_WORK = Path("/tmp/troupe-real-studio")
VIEW_SUFFIX = "_0001_00001.jpg"
"""Name ending of the views in ``train/``: ``<cam>_0001_00001.jpg``, <cam> zero-padded or not."""

FRAME_ID = "00001"
"""Frame id of the one frame in the bundle (the source's frame number)."""

TARGET_IOU = 0.8
"""The acceptance target of the initialisation for the mean IoU with the subtraction's
foreground over the views with plates."""

LEARNED_TARGET_IOU = 0.85
"""The acceptance figure of the initialisation in every view: IoU of the projected mesh with
the persons' learned mask, with the six plates and without them."""

PLATES = ("six", "none")
"""``--plates`` modes: the six cameras with their plates, or every view without a plate."""

ROI_RADIUS_M = 0.6
"""Radius of the person's cylinder about his found centre, metres (arms hanging or a little
out: ~0.35 m; a step: ~0.4 m)."""

ROI_HEADROOM_M = 0.15
"""The cylinder reaches this far above the stature the finder measured, metres."""

ROI_SAMPLES = (48, 12)
"""Points of the cylinder projected for its outline: (around, up)."""

LEG_PARTS = ("thigh_l", "thigh_r", "shank_l", "shank_r", "foot_l", "foot_r")
"""Template parts scored apart as the legs (the rest: the upper body)."""

SAME_MESH_M = 1e-4
"""Tracked and initialised meshes whose vertices all agree this well are one, metres."""

JOB_TIMEOUT_S = 3 * 3600.0
POLL_S = 2.0
RUN_FILE = "run.json"
"""What the run recorded in the work folder (timings, messages, persons, command)."""

OVERLAY_DIR = "real_studio"
REPORT_NAME = "REAL_STUDIO.md"


# ---------------------------------------------------------------------- the bundle
def source_files(data: Path) -> tuple[dict[str, Path], dict[str, Path]]:
    """({camera: view}, {camera: plate}) under ``data/train``; camera names as the calibration
    writes them ("7", not "007")."""
    train = data / "train"
    views = {str(int(p.name[: -len(VIEW_SUFFIX)])): p for p in train.glob(f"*{VIEW_SUFFIX}")}
    plates = {str(int(p.stem)): p for p in train.glob("*.jpg") if p.stem.isdigit()}
    if not views:
        raise SystemExit(f"{train}: expected <cam>{VIEW_SUFFIX} views")
    return views, plates


def kept_calibration(data: Path, cameras: set[str]) -> tuple[Calibration, list[str], list[str]]:
    """The EasyMocap calibration in ``data`` kept to those of ``cameras`` it calibrates, the
    reader's notes (cameras it skipped, image sizes it had to estimate) and the cameras of
    ``cameras`` it has no calibration for."""
    full = read_calibration(data)
    kept = tuple(c for c in full.cameras if c.name in cameras)
    missing = sorted(cameras - {c.name for c in kept})
    notes = list(full.warnings)
    if full.skipped:
        notes.append(f"cameras only in intri.yml, skipped: {', '.join(full.skipped)}")
    if missing:
        notes.append(f"views without a calibration, left out: {', '.join(missing)}")
    return Calibration(kept, up=full.up), notes, missing


def assemble_bundle(data: Path, bundle: Path, plates: str) -> tuple[Calibration, list[str]]:
    """Step 1 of the module docstring: ``bundle`` with calibration.json, cameras/<cam>/00001.jpg
    and, with ``plates`` "six", backgrounds/<cam>.png, for the cameras with a plate ("six") or
    every calibrated view ("none"). Returns (calibration, reader notes)."""
    views, plate_files = source_files(data)
    if plates == "six":
        if not plate_files:
            raise SystemExit(f"{data / 'train'}: expected <cam>.jpg plates")
        cams = set(plate_files) & set(views)
    else:
        cams = set(views)
    cal, notes, missing = kept_calibration(data, cams)
    if plates == "six" and missing:
        raise SystemExit(f"{data}: no calibration for the plate cameras {missing}")
    bundle.mkdir(parents=True)
    write_calibration_json(cal, bundle)
    for cam in cal.names:
        folder = bundle / "cameras" / cam
        folder.mkdir(parents=True)
        shutil.copyfile(views[cam], folder / f"{FRAME_ID}.jpg")
        if plates == "six":
            (bundle / "backgrounds").mkdir(exist_ok=True)
            with Image.open(plate_files[cam]) as plate:
                plate.convert("RGB").save(bundle / "backgrounds" / f"{cam}.png")
    return cal, notes


def size_check_message(bundle: Path) -> str:
    """What ``load_bundle`` says about the bundle without ``size_mismatch`` ("" if nothing)."""
    try:
        load_bundle(bundle)
    except BundleError as exc:
        return str(exc)
    return ""


# ---------------------------------------------------------------------- initialisation
@dataclass
class Run:
    """What one initialisation run recorded (seconds; paths as strings for run.json)."""

    mode: str
    persons: str
    init_dir: str
    bundle_message: str
    calibration_notes: list[str]
    initialising_s: float
    service_message: str = ""
    sequence_warnings: list[str] = field(default_factory=list)
    job_id: str = ""
    state: str = "succeeded"
    error: str | None = None
    results: str = ""
    upload_s: float = 0.0
    tracking_s: float = 0.0
    download_s: float = 0.0
    attempts: int = 1
    plates: str = "six"
    options: dict = field(default_factory=dict)
    """The job's options beyond the default ``{"tracking": {"processes": 1}}`` (``--options``)."""
    section: str = ""
    """The report section the run writes ("": its ``plates`` mode)."""


BASE_OPTIONS = {"tracking": {"processes": 1}}
"""Job options of every run (one process: another benchmark may share the machine)."""


def merged(base: dict, extra: dict) -> dict:
    """``base`` with ``extra`` merged in, nested dicts merged key by key."""
    out = dict(base)
    for k, v in extra.items():
        out[k] = merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def persons_request(persons: str) -> str | int:
    """``--persons`` as initialise_bundle takes it: "auto" or a count."""
    return persons if persons == "auto" else int(persons)


def run_in_process(
    bundle: Path, persons: str, work: Path, options: dict | None = None
) -> tuple[str, float]:
    """Step 3 in-process: ``initialise_bundle`` with crop, ``options`` read as the job reads
    them (``initialisation`` and ``tracking.silhouettes.learned``). Returns (out dir,
    seconds)."""
    from worker.vision.initialisation.auto import initialise_bundle
    from worker.vision.initialisation.first_pose import FirstPoseSettings

    options = options or {}
    tracking = TrackingSettings.model_validate(options.get("tracking") or {})
    out = work / "initialisation"
    t0 = time.monotonic()
    initialise_bundle(
        bundle,
        persons=persons_request(persons),
        out_dir=out,
        size_mismatch="crop",
        settings=FirstPoseSettings.model_validate(options.get("initialisation") or {}),
        seed=tracking.seed,
        learned=tracking.silhouettes.learned,
    )
    return str(out), time.monotonic() - t0


def _progress_printer(stages: dict[str, float]):
    """An ``on_update`` for ``TroupeClient.wait`` that prints stage changes and records when
    each stage was first seen (monotonic seconds) in ``stages``."""
    last = [""]

    def update(job) -> None:
        if job.progress is None:
            return
        p = job.progress
        stages.setdefault(p.stage, time.monotonic())
        line = f"{p.stage} {p.frame}/{p.n_frames}"
        if line != last[0]:
            print(f"  [{p.elapsed_s:7.1f} s] {line}", flush=True)
            last[0] = line

    return update


def run_service(bundle: Path, persons: str, work: Path, run: Run) -> None:
    """Step 3 through the service: the 422 without crop, then upload with crop, a job, wait,
    download. Fills the service fields of ``run``."""
    from client.client import ApiError, TroupeClient
    from server.auth import create_key
    from worker.capture.driver import INITIALISATION_DIR
    from worker.cli.demo import _free_port, _start_service, _stop, _wait_healthy
    from worker.jobs.layout import DataLayout

    data = work / "data"
    data.mkdir()
    key = create_key(DataLayout(data).keys_file, "real-studio")[1]
    port = _free_port()
    url = f"http://127.0.0.1:{port}"
    log = work / "service.log"
    service = _start_service(data, port, log)
    try:
        _wait_healthy(url, service, log)
        print(f"service: {url} (embedded Redis, 1 worker; log {log})", flush=True)
        with TroupeClient(url, key) as client:
            try:
                client.upload_sequence(bundle, name="trackmesh-studio")
            except ApiError as exc:
                run.service_message = str(exc)
            t0 = time.monotonic()
            seq = client.upload_sequence(bundle, name="trackmesh-studio", size_mismatch="crop")
            run.upload_s = time.monotonic() - t0
            run.sequence_warnings = list(seq.warnings)
            job = client.submit(
                seq.id,
                persons=persons_request(persons),
                options=merged(BASE_OPTIONS, run.options),
            )
            stages: dict[str, float] = {}
            started = time.monotonic()
            done = client.wait(
                job.id, timeout_s=JOB_TIMEOUT_S, poll_s=POLL_S, on_update=_progress_printer(stages)
            )
            finished = time.monotonic()
            track_start = stages.get("tracking", finished)
            run.initialising_s = track_start - stages.get("initialising", started)
            run.tracking_s = finished - track_start
            run.job_id, run.state, run.error = job.id, done.state.value, done.error
            run.attempts = done.attempts
            print(f"job {job.id}: {done.state.value} {done.error or ''}", flush=True)
            results = work / "results"
            t1 = time.monotonic()
            if done.state.value == "succeeded":
                client.download_all(job.id, results)
                run.results = str(results)
            run.download_s = time.monotonic() - t1
            run.init_dir = str(DataLayout(data).job_dir(job.id) / INITIALISATION_DIR)
    finally:
        _stop(service)


# ---------------------------------------------------------------------- meshes
def initialised_meshes(init_dir: Path) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], dict]:
    """({pid: (vertices (V, 3) m world, faces (T, 3) int)} of the templates posed at frame 0,
    the initialisation record)."""
    from worker.vision.body.gltf_template import load_template
    from worker.vision.initialisation.auto import RECORD_NAME

    record = json.loads((init_dir / RECORD_NAME).read_text())
    meshes = {}
    for pid, p in record["persons"].items():
        template = load_template(init_dir / p["template"], name=pid)
        meshes[pid] = (template.vertices, template.faces)
        legs = np.isin(template.face_parts, [template.part_names.index(n) for n in LEG_PARTS])
        record["persons"][pid]["leg_faces"] = legs
    return meshes, record


def tracked_meshes(results: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{pid: (vertices (V, 3) m, faces (T, 3))} of the job's tracked frame 0."""
    faces = result_faces(results / "result.glb")
    with np.load(results / "surfaces.npz") as npz:
        return {pid: (npz[pid][0], faces[pid]) for pid in npz.files}


def drop_if_same(tracked: dict, meshes: dict) -> tuple[dict | None, str]:
    """(None, a note) when the tracked frame 0 is the initialised mesh (the tracker starts
    from the first pose as given), else (tracked, "")."""
    if set(tracked) != set(meshes):
        return tracked, ""
    diff = max(float(np.abs(tracked[p][0] - meshes[p][0]).max()) for p in meshes)
    if diff > SAME_MESH_M:
        return tracked, ""
    return None, (
        f"The job's tracked frame 0 (`surfaces.npz`) is the initialised mesh itself (largest "
        f"vertex difference {diff:.1e} m), so it is not scored again."
    )


def cylinder_mask(camera: Camera, centre_xy: np.ndarray, top_m: float) -> np.ndarray:
    """Pixels inside the projected outline of a vertical cylinder (radius ROI_RADIUS_M about
    ``centre_xy`` (2,) m, z from 0 to ``top_m``): (H, W) bool, lens distortion included."""
    around, up = ROI_SAMPLES
    a = np.linspace(0.0, 2.0 * np.pi, around, endpoint=False)
    z = np.linspace(0.0, top_m, up)
    ring = centre_xy + ROI_RADIUS_M * np.stack([np.cos(a), np.sin(a)], axis=1)  # (A, 2)
    pts = np.concatenate([np.column_stack([ring, np.full(around, h)]) for h in z])
    pixels, depth = camera.project_with_depth(pts)
    out = np.zeros((camera.height, camera.width), np.uint8)
    hull = cv2.convexHull(np.round(pixels[depth > 0]).astype(np.int32))
    cv2.fillConvexPoly(out, hull, 1)
    return out.astype(bool)


SHIFT_ROWS = 0.3
"""Top share of the image rows (curtains, no person) the frame-plate shift is measured on."""


def plate_shift(image: np.ndarray, plate: np.ndarray) -> tuple[float, float]:
    """(dx, dy) pixels that the (cropped) frame is displaced by against its plate, by phase
    correlation of the grey top rows. image, plate: (H, W, 3) uint8 RGB."""
    rows = int(SHIFT_ROWS * image.shape[0])
    grey = [cv2.cvtColor(a[:rows], cv2.COLOR_RGB2GRAY).astype(np.float64) for a in (plate, image)]
    (dx, dy), _ = cv2.phaseCorrelate(grey[0], grey[1])
    return float(dx), float(dy)


def camera_span_deg(cameras: list[Camera], centre_xy: np.ndarray) -> float:
    """Angle, degrees, of the smallest sector about ``centre_xy`` (2,) m, seen from above, that
    holds every camera's position: 360 minus the largest gap between their azimuths."""
    az = np.sort([np.arctan2(*(c.center[:2] - centre_xy)[::-1]) for c in cameras])
    gaps = np.diff(np.concatenate([az, az[:1] + 2.0 * np.pi]))
    return float(np.degrees(2.0 * np.pi - gaps.max()))


def union_mask(camera: Camera, meshes: dict[str, tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """(H, W) bool: the union of the persons' filled projected meshes."""
    masks = [mesh_mask(camera, v, f) for v, f in meshes.values()]
    return np.logical_or.reduce(masks)


# ---------------------------------------------------------------------- scoring
@dataclass
class Scores:
    """IoU / precision / recall of one mesh mask against one foreground (dimensionless)."""

    iou: float
    precision: float
    recall: float

    @classmethod
    def of(cls, mesh: np.ndarray, fg: np.ndarray) -> Scores:
        """mesh, fg: (H, W) bool."""
        inter = np.count_nonzero(mesh & fg)
        return cls(
            iou(mesh, fg),
            inter / max(1, np.count_nonzero(mesh)),
            inter / max(1, np.count_nonzero(fg)),
        )


@dataclass
class ViewScores:
    """One camera: scores of the initialised (and tracked) mesh, whole view and inside the
    person's cylinder; the share of the foreground outside the cylinder; pixel counts."""

    cam: str
    init: Scores
    init_roi: Scores
    outside_share: float
    foreground_px: int
    plate_shift_px: tuple[float, float] = (0.0, 0.0)
    legs_precision: float = float("nan")
    upper_precision: float = float("nan")
    tracked: Scores | None = None
    tracked_roi: Scores | None = None


def part_precisions(camera: Camera, meshes: dict, leg_faces: dict, fg: np.ndarray):
    """(legs, upper body): the share of the pixels of each one's filled triangles that are
    foreground, fg (H, W) bool; leg_faces: {pid: (T,) bool, the leg triangles}."""
    legs, upper = [], []
    for pid, (v, f) in meshes.items():
        leg = leg_faces[pid]
        legs.append(mesh_mask(camera, v, f[leg]))
        upper.append(mesh_mask(camera, v, f[~leg]))
    legs, upper = np.logical_or.reduce(legs), np.logical_or.reduce(upper)
    return Scores.of(legs, fg).precision, Scores.of(upper, fg).precision


def score_view(
    bundle: Bundle,
    cam: str,
    meshes: dict,
    tracked: dict | None,
    roi_centres: list[tuple[np.ndarray, float]],
    leg_faces: dict,
) -> tuple[ViewScores, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """Scores of one view and its (image (H, W, 3), foreground, tracked mask or None, mesh
    mask) for the overlays. roi_centres: (centre (2,) m, top m) per person; leg_faces:
    {pid: (T,) bool}."""
    camera = bundle.calibration.camera(cam)
    image = bundle.image(cam, 0)
    fg = foreground_mask(image, bundle.background(cam), SilhouetteSettings())
    roi = np.logical_or.reduce([cylinder_mask(camera, c, top) for c, top in roi_centres])
    mesh = union_mask(camera, meshes)
    view = ViewScores(
        cam=cam,
        init=Scores.of(mesh, fg),
        init_roi=Scores.of(mesh & roi, fg & roi),
        outside_share=np.count_nonzero(fg & ~roi) / max(1, np.count_nonzero(fg)),
        foreground_px=int(np.count_nonzero(fg)),
        plate_shift_px=plate_shift(image, bundle.background(cam)),
    )
    view.legs_precision, view.upper_precision = part_precisions(camera, meshes, leg_faces, fg)
    track = None
    if tracked:
        track = union_mask(camera, tracked)
        view.tracked = Scores.of(track, fg)
        view.tracked_roi = Scores.of(track & roi, fg & roi)
    return view, image, fg, track, mesh


@dataclass
class LearnedViewScores:
    """One camera against the learned mask (step 4 of the module docstring): scores of the
    initialised (and tracked) mesh, the persons the learned stage found in the view, the
    mask's pixel count, per person the IoU with his own mask (0 where none was paired with
    him) and the share of the legs' and the upper body's mesh pixels on the mask."""

    cam: str
    init: Scores
    persons_found: int
    mask_px: int
    own_mask_iou: dict[str, float]
    legs_precision: float
    upper_precision: float
    tracked: Scores | None = None
    job_foreground_iou: float = float("nan")
    """IoU of the job's own frame-0 foreground (its ``silhouettes`` settings) with the mask."""


def learned_masks(bundle: Bundle) -> tuple[dict[str, np.ndarray], dict[str, list[np.ndarray]]]:
    """Frame 0's learned masks in every camera: ({camera: (H, W) bool, the union of the persons
    found}, {camera: [(H, W) bool of each person found]}), soft masks above
    ``LearnedMaskSettings.threshold``, persons of pose presence at least its ``min_presence``.
    Mode ``fuse`` so that the cameras with a plate ask the stage too (the default mode asks it
    only where there is no plate); the masks are the stage's whatever the mode."""
    settings = LearnedMaskSettings(mode="fuse")
    foreground = Foreground(bundle, SilhouetteSettings(learned=settings), given_masks=False)
    evidence = foreground.learned_evidence(0)
    if evidence is None:
        raise SystemExit("no learned evidence: the model files are missing (make models)")
    union, persons = {}, {}
    for cam in bundle.cameras:
        soft = max_soft_mask(evidence, cam, settings.min_presence)
        shape = (bundle.calibration.camera(cam).height, bundle.calibration.camera(cam).width)
        union[cam] = np.zeros(shape, bool) if soft is None else soft > settings.threshold
        found = evidence.found(cam, settings.min_presence).values()
        persons[cam] = [e.mask > settings.threshold for e in found]
    return union, persons


def score_learned_view(
    camera: Camera,
    mask: np.ndarray,
    person_masks: list[np.ndarray],
    meshes: dict,
    tracked: dict | None,
    leg_faces: dict,
) -> tuple[LearnedViewScores, np.ndarray, np.ndarray | None]:
    """Scores of one view against its learned mask (H, W) bool (the union; ``person_masks``:
    each person's) and its (mesh mask, tracked mask or None) for the overlays. leg_faces:
    {pid: (T,) bool}."""
    mesh = union_mask(camera, meshes)
    own = {pid: mesh_mask(camera, v, f) for pid, (v, f) in meshes.items()}
    pairing = pair_masks(own, person_masks)
    view = LearnedViewScores(
        cam=camera.name,
        init=Scores.of(mesh, mask),
        persons_found=len(person_masks),
        mask_px=int(np.count_nonzero(mask)),
        own_mask_iou={
            pid: iou(own[pid], person_masks[pairing[pid]]) if pid in pairing else 0.0 for pid in own
        },
        legs_precision=float("nan"),
        upper_precision=float("nan"),
    )
    view.legs_precision, view.upper_precision = part_precisions(camera, meshes, leg_faces, mask)
    track = None
    if tracked:
        track = union_mask(camera, tracked)
        view.tracked = Scores.of(track, mask)
    return view, mesh, track


def evaluate(
    bundle: Bundle,
    meshes: dict,
    tracked: dict | None,
    record: dict,
    overlay_dir: Path,
    silhouettes: SilhouetteSettings | None = None,
) -> tuple[list[ViewScores], list[LearnedViewScores], list[Path]]:
    """Steps 4 and 5: every view against its learned mask, overlays ``<cam>_learned_init.png``
    (and ``<cam>_learned_tracked.png``); every view with a plate against the subtraction,
    overlays ``<cam>_init.png`` (and ``<cam>_tracked.png``). Returns (subtraction scores per
    view with a plate, learned-mask scores per view, overlay paths)."""
    roi_centres = [
        (np.asarray(p["centre_xy_m"], np.float64), float(p["height_m"]) + ROI_HEADROOM_M)
        for p in record["persons"].values()
    ]
    leg_faces = {pid: p["leg_faces"] for pid, p in record["persons"].items()}
    t0 = time.monotonic()
    learned, person_masks = learned_masks(bundle)
    print(f"  learned masks of {len(learned)} views: {time.monotonic() - t0:.1f} s", flush=True)
    job_fg = Foreground(bundle, silhouettes or SilhouetteSettings()).by_camera(0)
    views, learned_views, overlays = [], [], []
    for cam in bundle.cameras:
        camera = bundle.calibration.camera(cam)
        image = bundle.image(cam, 0)
        lv, mesh, track = score_learned_view(
            camera, learned[cam], person_masks[cam], meshes, tracked, leg_faces
        )
        lv.job_foreground_iou = iou(job_fg[cam], learned[cam])
        learned_views.append(lv)
        overlays.append(overlay_dir / f"{cam}_learned_init.png")
        write_overlay(overlays[-1], image, learned[cam], [mesh])
        if track is not None:
            overlays.append(overlay_dir / f"{cam}_learned_tracked.png")
            write_overlay(overlays[-1], image, learned[cam], [track])
        line = f"  {cam}: IoU with the learned mask {lv.init.iou:.3f}"
        if bundle.background(cam) is not None:
            view, image, fg, track, mesh = score_view(
                bundle, cam, meshes, tracked, roi_centres, leg_faces
            )
            views.append(view)
            overlays.append(overlay_dir / f"{cam}_init.png")
            write_overlay(overlays[-1], image, fg, [mesh])
            if track is not None:
                overlays.append(overlay_dir / f"{cam}_tracked.png")
                write_overlay(overlays[-1], image, fg, [track])
            line += (
                f"; with the subtraction {view.init.iou:.3f} (in the person's cylinder "
                f"{view.init_roi.iou:.3f})"
            )
        print(line, flush=True)
    return views, learned_views, overlays


# ---------------------------------------------------------------------- report
def _cells(s: Scores | None) -> list[str]:
    return ["n/a"] * 3 if s is None else [f"{s.iou:.3f}", f"{s.precision:.3f}", f"{s.recall:.3f}"]


def _mean(values: list[Scores | None]) -> Scores | None:
    if not values or any(v is None for v in values):
        return None
    return Scores(
        *(float(np.mean([getattr(v, k) for v in values])) for k in Scores.__annotations__)
    )


PART_KEYS = ("legs_precision", "upper_precision")


def table(views: list[ViewScores]) -> list[str]:
    """Markdown rows: per view the initialised (and tracked) mesh against the whole foreground
    and inside the person's cylinder, and the share of the foreground outside it."""
    tracked = any(v.tracked is not None for v in views)
    head = ["view", "IoU", "precision", "recall", "IoU in cylinder", "prec. in cyl.",
            "recall in cyl.", "foreground outside cylinder", "frame-plate shift px",
            "legs on fg.", "upper body on fg."]  # fmt: skip
    if tracked:
        head += ["tracked IoU", "tracked prec.", "tracked recall", "tracked IoU in cyl."]
    rows = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]

    def row(name, init, roi, outside, shift, parts, track, track_roi) -> str:
        cells = [name, *_cells(init), *_cells(roi), outside, shift, *parts]
        if tracked:
            cells += [*_cells(track), _cells(track_roi)[0]]
        return "| " + " | ".join(cells) + " |"

    for v in views:
        rows.append(
            row(
                v.cam,
                v.init,
                v.init_roi,
                f"{v.outside_share:.2f}",
                f"{v.plate_shift_px[0]:+.1f}, {v.plate_shift_px[1]:+.1f}",
                (f"{v.legs_precision:.3f}", f"{v.upper_precision:.3f}"),
                v.tracked,
                v.tracked_roi,
            )
        )
    mean_outside = f"{np.mean([v.outside_share for v in views]):.2f}"
    rows.append(
        row(
            "**mean**",
            _mean([v.init for v in views]),
            _mean([v.init_roi for v in views]),
            mean_outside,
            "",
            tuple(f"{np.mean([getattr(v, k) for v in views]):.3f}" for k in PART_KEYS),
            _mean([v.tracked for v in views]),
            _mean([v.tracked_roi for v in views]),
        )
    )
    return rows


def persons_lines(record: dict) -> list[str]:
    """One markdown bullet per initialised person: centre, stature, shape, E_S."""
    lines = []
    for pid, p in record["persons"].items():
        shape = p.get("shape") or {}
        extra = ", ".join(f"{k} {v:.3g}" for k, v in shape.items() if isinstance(v, float))
        lines.append(
            f"  - {pid}: centre ({p['centre_xy_m'][0]:+.3f}, {p['centre_xy_m'][1]:+.3f}) m, "
            f"stature {p['height_m']:.3f} m, silhouette energy E_S {p['silhouette_energy']:.4g}"
            + (f"; shape: {extra}" if extra else "")
        )
    return lines


def verdict(views: list[ViewScores]) -> str:
    """The sentence on the target: the whole-foreground mean IoU is what the target names."""
    m = _mean([v.init for v in views])
    r = _mean([v.init_roi for v in views])
    ok = "meets" if m.iou >= TARGET_IOU else "misses"
    return (
        f"**Mean IoU of the initialised mesh with the foreground over the {len(views)} views "
        f"with plates: {m.iou:.3f}: it {ok} the target of {TARGET_IOU}.** Inside the person's "
        f"cylinder (what the plates differ in away from the person left out): {r.iou:.3f}."
    )


def learned_table(views: list[LearnedViewScores]) -> list[str]:
    """Markdown rows: per view the initialised (and tracked) mesh against the learned mask,
    whether its IoU reaches LEARNED_TARGET_IOU, the persons found, each person's IoU with his
    own mask and the legs' / upper body's share on the mask."""
    tracked = any(v.tracked is not None for v in views)
    pids = sorted({p for v in views for p in v.own_mask_iou})
    head = ["view", "IoU", f">= {LEARNED_TARGET_IOU}", "precision", "recall",
            "persons found", "mask px", *(f"{p} IoU with own mask" for p in pids),
            "legs on mask", "upper body on mask", "job's fg. IoU with mask"]  # fmt: skip
    if tracked:
        head += ["tracked IoU", "tracked prec.", "tracked recall"]
    rows = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    fg_iou = {v.cam: [v.job_foreground_iou] for v in views}
    fg_iou["**mean**"] = [v.job_foreground_iou for v in views]

    def row(name, init, met, found, px, own, parts, track) -> str:
        cells = [name, _cells(init)[0], met, *_cells(init)[1:], found, px, *own, *parts]
        cells.append(f"{np.mean(job):.3f}" if (job := fg_iou[name]) else "")
        if tracked:
            cells += _cells(track)
        return "| " + " | ".join(cells) + " |"

    for v in views:
        rows.append(
            row(
                v.cam,
                v.init,
                "yes" if v.init.iou >= LEARNED_TARGET_IOU else "no",
                str(v.persons_found),
                str(v.mask_px),
                [f"{v.own_mask_iou.get(p, 0.0):.3f}" for p in pids],
                (f"{v.legs_precision:.3f}", f"{v.upper_precision:.3f}"),
                v.tracked,
            )
        )
    met = sum(v.init.iou >= LEARNED_TARGET_IOU for v in views)
    rows.append(
        row(
            "**mean**",
            _mean([v.init for v in views]),
            f"{met} of {len(views)}",
            "",
            "",
            [f"{np.mean([v.own_mask_iou.get(p, 0.0) for v in views]):.3f}" for p in pids],
            tuple(f"{np.mean([getattr(v, k) for v in views]):.3f}" for k in PART_KEYS),
            _mean([v.tracked for v in views]),
        )
    )
    return rows


def learned_verdict(views: list[LearnedViewScores]) -> str:
    """The sentence on the acceptance figure: IoU >= LEARNED_TARGET_IOU in every view."""
    m = _mean([v.init for v in views])
    missed = [v for v in views if v.init.iou < LEARNED_TARGET_IOU]
    lo = min(views, key=lambda v: v.init.iou)
    hi = max(views, key=lambda v: v.init.iou)
    if missed:
        which = ", ".join(f"{v.cam} ({v.init.iou:.3f})" for v in missed)
        said = f"it is missed in {len(missed)} of the {len(views)} views: {which}"
    else:
        said = f"it is met in all {len(views)} views"
    return (
        f"**IoU of the initialised mesh with the learned mask >= {LEARNED_TARGET_IOU} in every "
        f"view: {said}.** Mean {m.iou:.3f} (precision {m.precision:.3f}, recall "
        f"{m.recall:.3f}); lowest {lo.cam} ({lo.init.iou:.3f}), highest {hi.cam} "
        f"({hi.init.iou:.3f})."
    )


def learned_paragraph(views: list[LearnedViewScores], record: dict, cameras: list[Camera]) -> str:
    """'Against the learned mask', from the measured numbers: where the mesh and the mask
    differ (too much or too little mesh, legs or upper body), the views without a person."""
    m = _mean([v.init for v in views])
    legs, upper = (float(np.mean([getattr(v, k) for v in views])) for k in PART_KEYS)
    persons = list(record["persons"].values())
    span = camera_span_deg(cameras, np.asarray(persons[0]["centre_xy_m"])) if persons else 0.0
    counts = {v.cam: v.persons_found for v in views}
    odd = {c: n for c, n in counts.items() if n != 1}
    excess = "mesh outside the mask" if m.precision < m.recall else "mask the mesh leaves out"
    lines = [
        f"- Mean precision {m.precision:.3f}, recall {m.recall:.3f}: the larger error is "
        f"{excess}. Of the pixels of the leg triangles {legs:.0%} lie on the mask, of the rest "
        f"of the body {upper:.0%}.",
        "- Persons the learned stage found per view: "
        + (
            "one in every view."
            if not odd
            else ", ".join(f"{c}: {n}" for c, n in odd.items()) + "; one in the others."
        ),
        f"- Seen from above, the {len(cameras)} cameras span {span:.0f} degrees about the person.",
        f"- Persons initialised: {len(persons)}.",
    ]
    return "\n".join(lines)


def finder_note(bundle: Bundle, why: str = "") -> str:
    """What ``find_persons`` alone makes of frame 0 with the count estimated (the merge of
    close candidates in ``auto.initialise_persons`` comes after it); ``why``: what was seen to
    split the person, in brackets after the distance."""
    from worker.vision.foreground import FIND_SILHOUETTE_SETTINGS
    from worker.vision.initialisation.auto import MIN_PERSON_SEPARATION_M, _closest_pair_m
    from worker.vision.initialisation.find_persons import find_persons

    foreground = Foreground(bundle, FIND_SILHOUETTE_SETTINGS, given_masks=False)
    found = find_persons(bundle.calibration, foreground.by_camera(0))
    if len(found) < 2:
        return f"The finder's own count estimate: {len(found)} person."
    closest = _closest_pair_m(found)
    merge = (
        "closer than {} m, `persons: auto` merges them"
        if closest < MIN_PERSON_SEPARATION_M
        else "not closer than {} m, `persons: auto` keeps them apart"
    ).format(f"MIN_PERSON_SEPARATION_M = {MIN_PERSON_SEPARATION_M}")
    return (
        f"The finder's own count estimate: {len(found)} candidates, the closest two "
        f"{closest:.2f} m apart{f' ({why})' if why else ''}; {merge}."
    )


def failure_paragraph(
    views: list[ViewScores], record: dict, cameras: list[Camera], finder: str, fused: bool = False
) -> str:
    """'Where it fails', from the measured numbers (which views, which error dominates).
    fused: the job's foreground was the subtraction fused with the learned mask (mode
    ``fuse``), not the subtraction scored here."""
    m = _mean([v.init for v in views])
    r = _mean([v.init_roi for v in views])
    worst = min(views, key=lambda v: v.init_roi.iou)
    best = max(views, key=lambda v: v.init_roi.iou)
    outside = np.mean([v.outside_share for v in views])
    shift = np.max([np.abs(v.plate_shift_px) for v in views], axis=0)
    persons = list(record["persons"].values())
    span = camera_span_deg(cameras, np.asarray(persons[0]["centre_xy_m"])) if persons else 0.0
    legs, upper = (float(np.mean([getattr(v, k) for v in views])) for k in PART_KEYS)
    girth = ", ".join(f"{(p.get('shape') or {}).get('girth', float('nan')):.2f}" for p in persons)
    lines = [
        f"- **The foreground is not the person alone.** On average {outside:.0%} of the "
        "foreground pixels lie outside the person's cylinder. The plates were shot at another "
        "time than the frame, and what changed in between is foreground too: the calibration "
        "checkerboard lies on the floor in every plate and not in the frame, cables, light "
        "stands and curtain folds moved, and the cropped frames sit up to "
        f"{shift[0]:.1f} px (x) and {shift[1]:.1f} px (y) off their plates (phase correlation "
        "of the top rows, column 'frame-plate shift px'), which turns every sharp edge of the "
        "studio into a thin line of foreground. No mesh of one person covers that: against "
        f"the whole foreground the recall is {m.recall:.3f} at a precision of "
        f"{m.precision:.3f}. The toy at the person's feet is in the frame and not in the "
        "plates, inside the cylinder: foreground no body mesh explains either.",
        f"- **Inside the cylinder** the mesh reaches IoU {r.iou:.3f} (precision "
        f"{r.precision:.3f}, recall {r.recall:.3f}); best view {best.cam} "
        f"({best.init_roi.iou:.3f}), worst {worst.cam} ({worst.init_roi.iou:.3f}). The mesh "
        "misses mostly below the hips: of the pixels of its leg triangles "
        f"{legs:.0%} are foreground, of the rest of the body {upper:.0%}. The light grey "
        "trousers on the light grey floor come out of the subtraction as background except "
        "their dark side stripes"
        + (
            ". The job did not fit this subtraction: with `fuse` its foreground was the "
            "subtraction near the learned mask and the confident learned mask (column 'job's "
            "fg. IoU with mask' of the learned-mask table), which holds the legs; the legs' "
            "share here is the subtraction's holes, not the mesh's error."
            if fused
            else ", so the strict visual hull has no legs (the finder found the person from the "
            "trunk) and the pose search had next to no leg silhouette to fit: the legs' pose is "
            "the least constrained part, and what is left near them is the board's difference "
            "and the toy."
        )
        + " The white shirt on the white curtains has holes in some views too. Recall below 1 "
        "inside the cylinder is that clutter next to the feet, which no body explains.",
        f"- **Six cameras on one side.** Seen from above, the cameras with plates span "
        f"{span:.0f} degrees about the person: the visual hull is long in depth, which inflates "
        f"its volume (the girth of the sized template: {girth}). {finder}",
        f"- Persons initialised: {len(persons)}.",
    ]
    return "\n".join(lines)


SECTION_MARK = "<!-- plates: {} -->"
"""Opens a ``--plates`` mode's section of the report; a run rewrites its own section only."""


def kept_sections(path: Path) -> tuple[dict[str, str], str]:
    """({mode: its section, marker line included} of an existing report, the notes written by
    hand after REPORT_NOTES); ({}, "") when there is no report."""
    if not path.is_file():
        return {}, ""
    text = path.read_text()
    body, _, notes = text.partition(REPORT_NOTES)
    pattern = re.compile("^" + re.escape(SECTION_MARK).replace(r"\{\}", r"(\w+)") + "$", re.M)
    marks = list(pattern.finditer(body))
    ends = [m.start() for m in marks[1:]] + [len(body)]
    sections = {
        m.group(1): body[m.start() : e].rstrip() + "\n" for m, e in zip(marks, ends, strict=True)
    }
    return sections, notes


def run_lines(run: Run, cal_cameras: list[str]) -> tuple[str, str]:
    """(how the run went, its seconds) as the report's bullets say them."""
    if run.mode == "service":
        seconds = (
            f"upload {run.upload_s:.1f}, initialisation {run.initialising_s:.1f}, tracking of "
            f"the frame {run.tracking_s:.1f}, download {run.download_s:.1f}"
        )
        if run.attempts > 1:
            seconds += (
                f"; the job ran {run.attempts} times: the queue lost the worker's lease during "
                "the initialisation (the machine was loaded) and re-enqueued the job, whose "
                "next generation reused the finished initialisation"
            )
        counted = "found and counted" if run.persons == "auto" else "the count given"
        options = (
            f"options `{json.dumps(merged(BASE_OPTIONS, run.options))}`"
            if run.options
            else "`options.tracking.processes: 1`"
        )
        how = (
            "through the HTTP service (`troupe serve --workers 1`, embedded Redis): the bundle "
            f"({len(cal_cameras)} cameras) uploaded as a zip with `size_mismatch=crop`, a job "
            f"with `persons: {persons_request(run.persons)!r}` ({counted}) and "
            f"{options}; job `{run.job_id}` {run.state}. The initialised "
            "mesh is the job's `initialisation/templates/<pid>.glb` (posed at frame 0); the "
            "tracked one is the job's frame 0 (`surfaces.npz`), tracked from it."
        )
    else:
        seconds = f"initialisation {run.initialising_s:.1f}"
        how = (
            "in-process: `worker.vision.initialisation.auto.initialise_bundle(..., persons="
            f"{run.persons!r}, size_mismatch='crop')`, the code the job's `initialising` "
            "stage calls, "
            + (
                f"the settings of the job options `{json.dumps(run.options)}`."
                if run.options
                else "default settings, seed 0."
            )
        )
    return how, seconds


def write_report(
    path: Path,
    command: str,
    run: Run,
    views: list[ViewScores],
    learned_views: list[LearnedViewScores],
    record: dict,
    overlays: list[Path],
    eval_s: float,
    cameras: list[Camera],
    tracked_note: str = "",
    finder: str = "",
) -> None:
    """docs/REAL_STUDIO.md (module docstring): this run's ``--plates`` section, everything from
    the run's own records; the other mode's section and the notes by hand are kept. views:
    the subtraction's scores (none without plates); learned_views: the learned mask's."""
    sections, notes = kept_sections(path)
    names = [c.name for c in cameras]
    how, seconds = run_lines(run, names)
    seconds += f", evaluation {eval_s:.1f} (the learned stage on every view included)"
    if run.mode == "service":
        seconds += (
            f"; wall clock seen by the client, polling every {POLL_S:.0f} s: the frame's "
            "tracking can end between two polls"
        )
    messages = [f"```\n{run.bundle_message}\n```"]
    if run.service_message:
        messages.append(
            "The service's answer to the same bundle uploaded without the option:\n\n"
            f"```\n{run.service_message}\n```"
        )
    if run.sequence_warnings:
        warnings = "\n".join(f"  - {w}" for w in run.sequence_warnings)
        messages.append(f"With `size_mismatch=crop` the sequence's warnings:\n\n{warnings}")
    cal_notes = "\n".join(f"  - {n}" for n in run.calibration_notes)
    section = run.section or run.plates
    folder = overlays[0].parent.name if overlays else f"plates_{section}"
    images = "\n".join(f"![{p.stem}]({OVERLAY_DIR}/{folder}/{p.name})" for p in overlays)
    job_settings = TrackingSettings.model_validate(
        merged(BASE_OPTIONS, run.options).get("tracking") or {}
    )
    mode = job_settings.silhouettes.learned.mode
    defaults = "default" if job_settings.silhouettes == SilhouetteSettings() else "the job's"
    with_options = f" with `--options '{json.dumps(run.options)}'`" if run.options else ""
    if run.plates == "six":
        title = f"With the six plates (`--plates six`{with_options}): cameras {', '.join(names)}"
        rule = (
            "the subtraction against the plate kept only near the person's learned mask, and "
            "the confident learned mask (`fuse`)"
            if mode == "fuse"
            else "the subtraction against the plate"
        )
        data = (
            f"the {len(names)} cameras with an empty-studio plate, the plates as "
            "`backgrounds/<cam>.png`. The five views without a plate are left out: with one "
            "frame the temporal background is the frame itself, so their subtraction would be "
            f"empty. The job's foreground ({defaults} `SilhouetteSettings`, learned masks in "
            f"mode `{mode}`) is {rule} in every camera"
        )
    else:
        title = f"Without plates (`--plates none`{with_options}): cameras {', '.join(names)}"
        data = (
            f"the {len(names)} calibrated views, no `backgrounds/`. The job's foreground "
            f"({defaults} `SilhouetteSettings`, learned masks in mode `{mode}`) is the union "
            "of the persons' learned masks in every camera"
        )
    learned = LearnedMaskSettings()
    learned_part = f"""### Against the learned mask

Per view: the initialised mesh projected with the lens model, every triangle filled, against
the learned mask of frame 0 (`worker.vision.learned`, BlazePose's segmentation, run here on
every view through `Foreground.learned_evidence`): the pixelwise maximum of the soft masks of
the persons found (pose presence >= {learned.min_presence}) above {learned.threshold}.
Precision: share of the mesh pixels on the mask; recall: share of the mask the mesh covers.
Own mask: the person's mesh against the mask paired with it (`real_footage.pair_masks`,
Hungarian on IoU). "Job's fg.": the foreground the job fitted (frame 0, its `silhouettes`
settings, `Foreground.by_camera`) against the same mask. The acceptance figure: IoU >=
{LEARNED_TARGET_IOU} in every view.

{chr(10).join(learned_table(learned_views))}

{learned_verdict(learned_views)} {tracked_note}

{learned_paragraph(learned_views, record, list(cameras))}
"""
    subtraction_part = ""
    if views:
        subtraction_part = f"""
### Against the subtraction

Per view: the same mesh against the foreground of background subtraction against the plate
(`foreground_mask`, default `SilhouetteSettings`). "In cylinder": both masks cut to the
projected outline of a vertical cylinder of radius {ROI_RADIUS_M} m about the person's found
centre, floor to stature + {ROI_HEADROOM_M} m. "Foreground outside cylinder": share of the
foreground pixels outside it.

{chr(10).join(table(views))}

{verdict(views)}

Where it fails against the subtraction:

{failure_paragraph(views, record, list(cameras), finder, mode == "fuse")}
"""
    finder_line = "" if views else f"\n{finder}\n"
    tracked_names = (
        ", `tracked` the job's frame 0" if any("_tracked" in p.name for p in overlays) else ""
    )
    sections[section] = f"""{SECTION_MARK.format(section)}
## {title}

Written by `{command}` (`.venv/bin/python` from the repository root).

- Machine: {machine()}; shared with other work, so the seconds vary.
- Data: `../shared/testdata/zhu-lebin__trackmesh_gui` (read in place), EasyMocap
  calibration, one frame, 1923 x 1080 views: {data}.
- Calibration (`read_calibration` on the EasyMocap pair, kept to those cameras); the
  reader's notes:
{cal_notes}
- Run: {how}
- Seconds: {seconds}.

Persons found:
{chr(10).join(persons_lines(record))}
{finder_line}
### The 3 px: what the size check says

`load_bundle` on the bundle without `size_mismatch`:

{(chr(10) * 2).join(messages)}

{learned_part}{subtraction_part}
Overlays (red, filled and outlined: the projected mesh; white outline: `_learned_` the learned
mask, else the subtraction's foreground; `init` the initialised mesh{tracked_names}):

{images}
"""
    order = [m for m in PLATES if m in sections] + [m for m in sections if m not in PLATES]
    body = "\n".join(sections[m] for m in order)
    text = f"""# Real studio frame: first-frame initialisation (zhu-lebin/trackmesh_gui)

One section per `--plates` mode of `benchmarks/real_studio.py` (and per `--section` of a run
with job options), each written by its own run (which keeps the others); nothing above the
notes line is typed by hand. The acceptance
figure: the person found from the one frame, and the IoU of the initialised mesh with his
learned mask >= {LEARNED_TARGET_IOU} in every view, with and without the six plates.

{body}
{REPORT_NOTES}{notes}"""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


# ---------------------------------------------------------------------- main
def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--work", type=Path, default=DEFAULT_WORK, help="emptied first")
    parser.add_argument("--docs", type=Path, default=REPO_ROOT / "docs")
    parser.add_argument("--persons", default="auto", help="auto or a count")
    parser.add_argument(
        "--plates",
        choices=PLATES,
        default="six",
        help="six: the cameras with a plate, with it; none: every view, no plate",
    )
    parser.add_argument(
        "--options", default="{}", help="job options, JSON (merged into the default)"
    )
    parser.add_argument(
        "--section",
        default="",
        help="report section and overlay folder (a word; default: the --plates mode)",
    )
    parser.add_argument(
        "--in-process", action="store_true", help="initialise_bundle here, no service"
    )
    parser.add_argument(
        "--reuse", action="store_true", help="evaluate the run kept in --work again"
    )
    return parser.parse_args(argv)


def initialise(args: argparse.Namespace, command: str) -> Run:
    """Steps 1-3 into an emptied ``args.work``; the run is recorded in WORK/run.json."""
    work = args.work
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    bundle = work / "bundle"
    _, notes = assemble_bundle(args.data, bundle, args.plates)
    run = Run(
        mode="in-process" if args.in_process else "service",
        persons=args.persons,
        init_dir="",
        bundle_message=size_check_message(bundle),
        calibration_notes=notes,
        initialising_s=0.0,
        plates=args.plates,
        options=json.loads(args.options),
        section=args.section,
    )
    print(run.bundle_message, flush=True)
    if args.in_process:
        run.init_dir, run.initialising_s = run_in_process(bundle, args.persons, work, run.options)
    else:
        run_service(bundle, args.persons, work, run)
    (work / RUN_FILE).write_text(json.dumps(asdict(run) | {"command": command}, indent=1))
    return run


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.section and not re.fullmatch(r"\w+", args.section):
        raise SystemExit(f"--section {args.section!r}: one word (letters, digits, _)")
    args_text = shlex.join(argv if argv is not None else sys.argv[1:])
    command = f"benchmarks/real_studio.py {args_text}".strip()
    if args.reuse:
        recorded = json.loads((args.work / RUN_FILE).read_text())
        command = recorded.pop("command").strip() + f" (evaluated again with {command})"
        run = Run(**recorded)
        if run.plates != args.plates:
            raise SystemExit(f"{args.work} holds a --plates {run.plates} run, not {args.plates}")
        if args.section:
            run.section = args.section
    else:
        run = initialise(args, command)
    if run.state != "succeeded":
        print(f"the job did not succeed: {run.error}; see {args.work / 'service.log'}")
        return 1
    t0 = time.monotonic()
    bundle = load_bundle(args.work / "bundle", size_mismatch="crop")
    meshes, record = initialised_meshes(Path(run.init_dir))
    tracked = tracked_meshes(Path(run.results)) if run.results else None
    tracked_note = ""
    if tracked is not None:
        tracked, tracked_note = drop_if_same(tracked, meshes)
    overlay_dir = args.docs / OVERLAY_DIR / f"plates_{run.section or run.plates}"
    shutil.rmtree(overlay_dir, ignore_errors=True)
    job_settings = TrackingSettings.model_validate(
        merged(BASE_OPTIONS, run.options).get("tracking") or {}
    )
    views, learned, overlays = evaluate(
        bundle, meshes, tracked, record, overlay_dir, job_settings.silhouettes
    )
    eval_s = time.monotonic() - t0
    print("\n".join(learned_table(learned)))
    print(learned_verdict(learned))
    if views:
        print("\n".join(table(views)))
        print(verdict(views))
    report = args.docs / REPORT_NAME
    cameras = list(bundle.calibration.cameras)
    # What splits the person in two with the plates: seen in the plate run's hull.
    why = "the long trunk section fails the one-trunk radius test" if views else ""
    finder = finder_note(bundle, why)
    write_report(
        report,
        command,
        run,
        views,
        learned,
        record,
        overlays,
        eval_s,
        cameras,
        tracked_note,
        finder,
    )
    print(f"wrote {report} and {len(overlays)} overlays; run kept in {args.work}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
