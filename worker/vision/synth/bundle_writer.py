"""`troupe synth`: synthetic multi-camera bundles with exact ground truth.

Writes the bundle layout of docs/ARCHITECTURE.md ("Bundle layout"):

    calibration.json                    (with calibration jitter, if asked)
    cameras/<cam>/<frame>.png           rendered frames, <frame> = 6-digit index
    backgrounds/<cam>.png               background plates (the empty studio)
    masks/<cam>/<frame>.png             foreground masks 0/255 (with silhouette noise, if asked)
    templates/<person>.glb              rigged template per person, posed at frame 0
    ground_truth/labels/<cam>/<frame>.png   0 = background, k = person k (exact)
    ground_truth/parts/<cam>/<frame>.png    0 = background, 1 + body-part index (exact)
    ground_truth/joints.json            joint world positions (m) per frame, person, joint
    ground_truth/vertices.npz           per person (F, V, 3) float32 surface, metres
    ground_truth/poses.npz              per person (F, D) Theta relative to the rest skeleton
    ground_truth/calibration.json       the true calibration the images were rendered with
    synth.json                          the options used

Same options -> same bytes (fixed seeds everywhere, no timestamps in any file).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from worker.vision.body.human_skeleton import BODY_PARTS
from worker.vision.body.template import BodyTemplate, rereference
from worker.vision.calibration import Calibration, write_calibration_json
from worker.vision.npz_io import write_npz
from worker.vision.render import RenderMesh, SceneRenderer
from worker.vision.synth.scene import (
    Studio,
    Wobble,
    add_sensor_noise,
    clothing_palettes,
    disturb_silhouette,
    face_shading,
    jitter_camera,
)
from worker.vision.synth.surface_texture import PersonLook, hit_points

#: Statures of persons 1..4, metres, before a per-seed variation of +-3 cm.
PERSON_HEIGHTS_M = (1.78, 1.64, 1.86, 1.70)
#: Girth scales of persons 1..4 (1 = average build).
PERSON_GIRTHS = (1.05, 0.92, 1.15, 1.0)
#: Camera ring: radius (m), heights (m), look-at point (m) and horizontal field of view (deg).
RING_RADIUS_M = 4.2
RING_HEIGHTS_M = (1.0, 2.2)
RING_LOOK_AT_M = (0.0, 0.0, 0.95)
RING_FOV_DEG = 45.0
#: Skeletons and bodies of the persons: "human" = Troupe's parametric human (39 DoF);
#: "bvh" = the salsa take's own 43-joint skeleton with a body built from its bones
#: (worker.vision.synth.bvh_rig), templates/<p>.glb with that skeleton; "xbot" = the Mixamo
#: Xbot model's own 67-joint rig, mesh and skin dancing the salsa take
#: (worker.vision.synth.xbot_rig).
RIGS = ("human", "bvh", "xbot")
#: Rigs whose skeleton comes with its motion (the salsa take, 1 or 2 persons).
SALSA_RIGS = ("bvh", "xbot")
#: Zero-padded width of frame file names.
FRAME_DIGITS = 6


@dataclass(frozen=True)
class SynthOptions:
    """Arguments of `troupe synth`, with units."""

    persons: int = 2
    cameras: int = 8
    frames: int = 10
    width: int = 1000  # pixels
    height: int = 1000  # pixels
    seed: int = 0
    motion: str = "hug"
    fps: float = 25.0  # frames per second
    similar_tones: bool = False
    identical_clothes: bool = False
    sensor_noise: float = 0.0  # std, grey levels of 255
    silhouette_noise: float = 0.0  # fraction of mask boundary pixels disturbed
    calib_jitter_px: float = 0.0  # pixels
    wobble_m: float = 0.0  # metres
    person_heights_m: tuple[float, ...] = field(default=())  # overrides PERSON_HEIGHTS_M
    rig: str = "human"  # RIGS: the persons' skeleton and body
    distortion_k1: float = 0.0  # radial distortion k1 of every camera (OpenCV), unit-less

    def validate(self) -> None:
        problems = []
        if not 1 <= self.persons <= 4:
            problems.append(f"persons must be 1..4, got {self.persons}")
        if not 4 <= self.cameras <= 12:
            problems.append(f"cameras must be 4..12, got {self.cameras}")
        if self.frames < 1:
            problems.append(f"frames must be >= 1, got {self.frames}")
        if self.width < 16 or self.height < 16:
            problems.append(f"image size must be at least 16x16, got {self.width}x{self.height}")
        if self.identical_clothes and self.persons < 2:
            problems.append("identical_clothes needs at least 2 persons")
        if self.rig not in RIGS:
            problems.append(f"rig must be one of {', '.join(RIGS)}, got {self.rig!r}")
        if self.rig in SALSA_RIGS and (self.motion != "salsa" or self.persons > 2):
            problems.append(f"rig {self.rig} plays the salsa take: motion salsa, 1 or 2 persons")
        if problems:
            raise ValueError("; ".join(problems))


def person_ids(n: int) -> list[str]:
    """Person names used in bundles: p1, p2, ... (label k in label maps is person p<k>)."""
    return [f"p{k + 1}" for k in range(n)]


def _write_png(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")


def _templates(
    options: SynthOptions, rng: np.random.Generator
) -> tuple[list[BodyTemplate], list[PersonLook]]:
    """The persons' templates (reference pose, COLOR_0 their albedo) and their looks."""
    from worker.vision.body.human_template import BodyShape, human_template

    palettes = clothing_palettes(
        options.persons,
        rng,
        similar_tones=options.similar_tones,
        identical=options.identical_clothes,
    )
    out, looks = [], []
    if options.rig in SALSA_RIGS:
        return _salsa_rig_templates(options, palettes, rng)
    for k, pid in enumerate(person_ids(options.persons)):
        h = (
            options.person_heights_m[k]
            if k < len(options.person_heights_m)
            else PERSON_HEIGHTS_M[k] + rng.uniform(-0.03, 0.03)
        )
        shape = BodyShape(height_m=float(h), girth=PERSON_GIRTHS[k])
        t = human_template(shape, name=pid, colors=palettes[k])
        phase = rng.uniform(0, 2 * np.pi, size=3)
        base = np.array([palettes[k][BODY_PARTS[p]] for p in range(len(BODY_PARTS))])[
            t.vertex_parts
        ]
        look = PersonLook.of(t, base, phase, k)
        t.colors = look.vertex_colours(t.vertices)
        t.metadata["height_m"] = float(h)
        out.append(t)
        looks.append(look)
    return out, looks


def _salsa_rig_templates(
    options: SynthOptions, palettes: list, rng: np.random.Generator
) -> tuple[list[BodyTemplate], list[PersonLook]]:
    """Templates and looks of a rig in SALSA_RIGS; their motion is set aside in metadata
    ("thetas", (F, D)) since it comes with the skeleton (worker.vision.synth.bvh_rig,
    worker.vision.synth.xbot_rig)."""
    pids = person_ids(options.persons)
    if options.rig == "xbot":
        from worker.vision.synth.xbot_rig import salsa_xbot_persons

        templates, thetas = salsa_xbot_persons(pids, options.frames, options.fps)
    else:
        from worker.vision.synth.bvh_rig import salsa_rig_persons

        templates, thetas = salsa_rig_persons(
            pids, options.frames, options.fps, [PERSON_GIRTHS[k] for k in range(len(pids))]
        )
    looks = []
    for k, (t, th) in enumerate(zip(templates, thetas, strict=True)):
        phase = rng.uniform(0, 2 * np.pi, size=3)
        base = np.array([palettes[k][BODY_PARTS[p]] for p in range(len(BODY_PARTS))])[
            t.vertex_parts
        ]
        look = PersonLook.of(t, base, phase, k)
        t.colors = look.vertex_colours(t.vertices)
        t.metadata["thetas"] = th
        looks.append(look)
    return templates, looks


def _ring(options: SynthOptions) -> Calibration:
    from dataclasses import replace

    ring = _plain_ring(options)
    if options.distortion_k1 == 0.0:
        return ring
    dist = np.array([options.distortion_k1, 0.0, 0.0, 0.0, 0.0])
    return Calibration(tuple(replace(c, dist=dist) for c in ring.cameras), up=ring.up)


def _plain_ring(options: SynthOptions) -> Calibration:
    from worker.vision.calibration.ring import synthetic_ring

    return synthetic_ring(
        options.cameras,
        options.width,
        options.height,
        radius=RING_RADIUS_M,
        heights=RING_HEIGHTS_M,
        look_at=RING_LOOK_AT_M,
        fov_deg=RING_FOV_DEG,
        seed=options.seed,
    )


@dataclass(frozen=True)
class SynthReport:
    """What one synthesis did: where, and how long (seconds) set-up and each frame took."""

    out: Path
    options: SynthOptions
    setup_s: float
    frame_s: tuple[float, ...]

    def __str__(self) -> str:
        o = self.options
        per_frame = float(np.median(self.frame_s)) if self.frame_s else 0.0
        return (
            f"wrote {self.out}: {o.persons} persons, {o.cameras} cameras, {o.frames} frames of "
            f"{o.width}x{o.height}; set-up {self.setup_s:.1f} s, {per_frame:.2f} s per frame (median)"
        )


def synthesize(out: str | Path, options: SynthOptions, *, progress: bool = False) -> SynthReport:
    """Render the bundle described by ``options`` into ``out``; returns timings and a summary."""
    from worker.vision.synth.motions import make_motion

    options.validate()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    rng = np.random.default_rng(options.seed)
    templates, looks = _templates(options, rng)
    if options.rig in SALSA_RIGS:
        thetas = [t.metadata.pop("thetas") for t in templates]
    else:
        thetas = make_motion(
            options.motion,
            [t.skeleton for t in templates],
            options.frames,
            options.fps,
            options.seed,
        )
    truth = _write_calibrations(out, options)
    plates = _write_backgrounds(out, options, truth, rng)
    pids = person_ids(options.persons)
    _write_templates(out, pids, templates, thetas)

    wobbles = [
        Wobble(options.wobble_m, np.random.default_rng([options.seed, 3, k]))
        for k in range(len(pids))
    ]
    renderer: SceneRenderer | None = None
    gt_vertices = [np.zeros((options.frames, t.n_vertices, 3), np.float32) for t in templates]
    joints: dict[str, list[list[list[float]]]] = {pid: [] for pid in pids}

    frames = range(options.frames)
    bar = None
    if progress:
        from rich.progress import Progress

        bar = Progress(transient=True)
        bar.start()
        task = bar.add_task("synthesising", total=options.frames)
    setup_s = time.perf_counter() - t_start
    frame_s = []
    try:
        for f in frames:
            t_frame = time.perf_counter()
            meshes = _pose_persons(
                f, options, pids, templates, thetas, wobbles, gt_vertices, joints
            )
            if renderer is None:
                renderer = SceneRenderer(meshes)
            else:
                renderer.update(meshes)
            shading = [face_shading(m.vertices, m.faces) for m in meshes]
            layers = renderer.render_many(list(truth.cameras))
            for cam, lay in zip(truth.cameras, layers, strict=True):
                image = _shade_view(cam, lay, plates[cam.name], meshes, shading, templates, looks)
                _write_view(out, options, truth, f, cam, lay, image)
            frame_s.append(time.perf_counter() - t_frame)
            if bar is not None:
                bar.advance(task)
    finally:
        if bar is not None:
            bar.stop()

    _write_ground_truth(out, options, pids, templates, thetas, joints, gt_vertices)
    return SynthReport(out=out, options=options, setup_s=setup_s, frame_s=tuple(frame_s))


def _write_calibrations(out: Path, options: SynthOptions) -> Calibration:
    """The true camera ring (ground_truth/calibration.json) and the calibration handed to the
    tracker, jittered by ``calib_jitter_px`` (calibration.json). Returns the true one."""
    truth = _ring(options)
    jitter_rng = np.random.default_rng([options.seed, 1])
    written = Calibration(
        cameras=tuple(jitter_camera(c, options.calib_jitter_px, jitter_rng) for c in truth.cameras),
        up=truth.up,
    )
    write_calibration_json(written, out / "calibration.json")
    (out / "ground_truth").mkdir(exist_ok=True)
    write_calibration_json(truth, out / "ground_truth" / "calibration.json")
    return truth


def _write_backgrounds(
    out: Path, options: SynthOptions, truth: Calibration, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    """The empty studio seen by every camera, written as backgrounds/<camera>.png. Returns
    {camera: (H, W, 3) uint8 plate}."""
    studio = Studio(np.random.default_rng([options.seed, 2]))
    plates = {cam.name: studio.background(cam) for cam in truth.cameras}
    for name, plate in plates.items():
        _write_png(out / "backgrounds" / f"{name}.png", add_sensor_noise(plate, 0.0, rng))
    return plates


def _write_templates(
    out: Path, pids: list[str], templates: list[BodyTemplate], thetas: list[np.ndarray]
) -> None:
    """Every person's template re-referenced to its frame-0 pose, templates/<pid>.glb."""
    from worker.vision.body.gltf_writer import write_template_glb

    for pid, tmpl, theta in zip(pids, templates, thetas, strict=True):
        (out / "templates").mkdir(exist_ok=True)
        posed0 = rereference(tmpl, theta[0], name=pid)
        write_template_glb(posed0, out / "templates" / f"{pid}.glb")


def _pose_persons(
    f: int,
    options: SynthOptions,
    pids: list[str],
    templates: list[BodyTemplate],
    thetas: list[np.ndarray],
    wobbles: list[Wobble],
    gt_vertices: list[np.ndarray],
    joints: dict[str, list],
) -> list[RenderMesh]:
    """Every person skinned at frame f and displaced by its wobble (metres); the vertices
    go into gt_vertices[k][f] and the joint positions (metres, 9 decimals) into joints.
    Returns one RenderMesh per person (person id k + 1)."""
    time_s = f / options.fps
    meshes = []
    for k, (tmpl, theta) in enumerate(zip(templates, thetas, strict=True)):
        posed = tmpl.pose(theta[f])
        posed = wobbles[k].displace(tmpl.vertices, posed, tmpl.faces, time_s)
        gt_vertices[k][f] = posed
        joints[pids[k]].append(tmpl.skeleton.joint_positions(theta[f]).round(9).tolist())
        meshes.append(RenderMesh(posed, tmpl.faces, k + 1, tmpl.face_parts.astype(np.int16)))
    return meshes


def _shade_view(
    cam,
    lay,
    plate: np.ndarray,
    meshes: list[RenderMesh],
    shading: list[np.ndarray],
    templates: list[BodyTemplate],
    looks: list[PersonLook],
) -> np.ndarray:
    """One camera's image before sensor noise: the plate (H, W, 3) with every person's
    pixels painted with its look's albedo at the hit surface point times the face shading."""
    image = plate.copy()
    hit = lay.mesh >= 0
    for k in range(len(meshes)):
        pixels = np.argwhere(hit & (lay.mesh == k))
        faces = lay.face[pixels[:, 0], pixels[:, 1]]
        points, vertex = hit_points(
            cam, lay, pixels, meshes[k].vertices, templates[k].vertices,
            templates[k].faces,
        )  # fmt: skip
        image[pixels[:, 0], pixels[:, 1]] = (
            looks[k].albedo(points, vertex) * shading[k][faces, None]
        )
    return image


def _write_view(
    out: Path, options: SynthOptions, truth: Calibration, f: int, cam, lay, image: np.ndarray
) -> None:
    """Frame f of one camera: the noisy image (cameras/), the disturbed silhouette (masks/)
    and the ground-truth person labels and body parts (ground_truth/labels, parts)."""
    noise_rng = np.random.default_rng([options.seed, 4, f, truth.names.index(cam.name)])
    frame_name = f"{f:0{FRAME_DIGITS}d}.png"
    _write_png(
        out / "cameras" / cam.name / frame_name,
        add_sensor_noise(image, options.sensor_noise, noise_rng),
    )
    mask = disturb_silhouette(lay.person > 0, options.silhouette_noise, noise_rng)
    _write_png(out / "masks" / cam.name / frame_name, mask.astype(np.uint8) * 255)
    _write_png(out / "ground_truth" / "labels" / cam.name / frame_name, lay.person)
    _write_png(
        out / "ground_truth" / "parts" / cam.name / frame_name,
        (lay.part.astype(np.int32) + 1).astype(np.uint8),
    )


def _write_ground_truth(
    out: Path,
    options: SynthOptions,
    pids: list[str],
    templates: list[BodyTemplate],
    thetas: list[np.ndarray],
    joints: dict[str, list],
    gt_vertices: list[np.ndarray],
) -> None:
    """ground_truth/joints.json (metres), vertices.npz, poses.npz (with faces) and
    synth.json (the options and the persons' heights, metres)."""
    gt = out / "ground_truth"
    joints_doc = {
        "units": "m",
        "fps": options.fps,
        "frames": options.frames,
        "persons": {
            pid: {"joint_names": templates[k].skeleton.names, "positions": joints[pid]}
            for k, pid in enumerate(pids)
        },
    }
    (gt / "joints.json").write_text(json.dumps(joints_doc, separators=(",", ":")))
    write_npz(gt / "vertices.npz", {pid: v for pid, v in zip(pids, gt_vertices, strict=True)})
    write_npz(
        gt / "poses.npz",
        {pid: np.asarray(th, np.float64) for pid, th in zip(pids, thetas, strict=True)}
        | {f"{pid}_faces": t.faces for pid, t in zip(pids, templates, strict=True)},
    )
    doc = asdict(options)
    doc["person_heights_m"] = [t.metadata["height_m"] for t in templates]
    (out / "synth.json").write_text(json.dumps(doc, indent=2, sort_keys=True))
