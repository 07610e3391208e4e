"""`persons: auto`: persons, templates and first poses from the frames and the calibration.

``initialise_bundle`` runs, on frame 0 of a bundle:

1. foreground masks: the bundle's ``masks/`` when it has them, else, for cameras without a
   plate, the union of the persons' learned masks (``learned``: the tracking settings'
   ``silhouettes.learned``), else background subtraction against its plates or a temporal
   background (``worker.vision.foreground.Foreground``);
2. person finding. When frame 0's foreground came from the learned masks (some camera without
   a plate or masks, ``learned`` not ``off``): the persons' learned landmarks associated across
   the views, looked for again in the views that missed them and triangulated
   (``landmark_persons``): ground position the hip centre, stature from the landmarks; the
   masks of the persons found again are added to that view's foreground. Where the visual
   hull of that foreground (below) gives the same persons (as many, each within
   ``MIN_PERSON_SEPARATION_M``), its candidates are kept; else the landmarks' persons are.
   Otherwise, or when the landmarks find nobody (or fewer than K), the paper's way: the
   visual hull of the foreground, clustered on the floor (``find_persons``), K given or found;
3. template sizing per person (``sizing.size_template``: stature and girth from the hull; for
   the persons from the landmarks their stature, and the girth from their share of the hull of
   the foreground (``find_persons.persons_at`` at their centres), girth 1 when it has none);
4. first poses (``first_pose``; for a person found from the landmarks also with his
   triangulated landmarks projected into every view, in the keypoint term and the joint rows),
   one person after the other: the foreground is split between
   the persons' meshes (``split``; persons not yet posed stand in as their templates in the
   reference pose), then, once everyone is posed, every person is refined once more against
   the split by the posed meshes (local + misaligned-limb global optimisation);
5. writes ``out_dir/templates/<pid>.glb`` posed at frame 0 (the bundle convention of
   docs/ARCHITECTURE.md, "Bundle layout": tracking starts at Theta = 0 from them) and
   ``out_dir/initialisation.json`` (centres, heights, poses, energies, warnings), the latter
   last: it marks the initialisation done.

Warnings (the record's ``warnings``, one line each; the job shows them): the masks had to be
repaired for the hull (``find_persons.consistent_hull``), or fewer persons were found than
asked. Two candidates closer than ``MIN_PERSON_SEPARATION_M`` are one person cut in two, with
the count estimated or given alike: asked for 2 persons in Pose2Sim's Demo_MultiPerson, whose
second person stands still and so is background, k-means cut the one walking man into halves
0.09 m apart. The finder is asked again for one fewer, and the warning says so.

Persons found are named p1, p2, ... in the finder's order (centre x, then y). Templates given
for some persons (``fixed``: already posed at frame 0) take the candidates nearest to their
pelvis; only the others are initialised, with the fixed persons' meshes as occluders.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from worker.vision.body.template import BodyTemplate
from worker.vision.bundle import Bundle, load_bundle
from worker.vision.calibration import Calibration
from worker.vision.foreground import FIND_SILHOUETTE_SETTINGS, Foreground
from worker.vision.foreground.settings import LearnedMaskSettings
from worker.vision.initialisation.first_pose import (
    FirstPoseSettings,
    initial_pose_search,
    refine_pose,
)
from worker.vision.tracking.observations import observe

#: Name of the record written after the templates: its presence marks a finished initialisation.
RECORD_NAME = "initialisation.json"
#: Folder of the posed templates under ``out_dir``.
TEMPLATES_DIR = "templates"
#: Two persons' trunk axes are at least this far apart on the floor, metres (a hugging pair:
#: ~0.35 m). Candidates closer than this are one person split in two and the finder is asked
#: again for one person fewer (module docstring).
MIN_PERSON_SEPARATION_M = 0.25
#: A person found from the landmarks is sized on his hull voxels (girth) when he has this many.
MIN_SIZING_VOXELS = 10


class InitialisationError(ValueError):
    """The bundle cannot be initialised as asked (no person found, bad count)."""


@dataclass
class PersonInit:
    """What the initialisation found for one person: ground position (2,) m, stature m, the
    template (reference pose), its first-frame pose theta (D,) and E_S there (eq. (7))."""

    pid: str
    centre_xy: np.ndarray
    height_m: float
    template: BodyTemplate
    theta: np.ndarray
    energy: float = float("nan")
    landmarks: list[np.ndarray | None] | None = None
    """Per camera his learned landmarks (33, 3) px and visibility (his triangulated landmarks
    projected, ``_projected_landmarks``), or None: the first pose from the silhouettes only."""


def _frame0_foreground(bundle: Bundle, learned: LearnedMaskSettings | None = None) -> Foreground:
    """Frame 0's foreground: the bundle's masks when every camera has one, else the learned
    masks (``learned``; None: the foreground defaults) or the person-finding subtraction
    against plates or the temporal background."""
    all_masks = all(bundle.mask_path(cam, 0) is not None for cam in bundle.cameras)
    settings = FIND_SILHOUETTE_SETTINGS
    if learned is not None:
        settings = settings.model_copy(update={"learned": learned})
    return Foreground(bundle, settings, given_masks=all_masks)


def _landmark_candidates(
    bundle: Bundle, cameras, foreground: Foreground, count: int | None
) -> list | None:
    """Step 2 from the learned landmarks (module docstring): the persons of frame 0 by
    association, re-acquisition and triangulation (``landmark_persons``), sorted like the
    hull's candidates; the ``count`` of most views (then least error) when a count is given.
    None when frame 0's foreground used no learned evidence, nobody was found, or fewer
    persons than ``count``: the hull decides then."""
    evidence = foreground.learned_evidence(0)
    stage = foreground.person_masks.stage
    if evidence is None or stage is None:
        return None
    from worker.vision.initialisation.landmark_persons import landmark_persons

    images = {c.name: bundle.image(c.name, 0) for c in cameras}
    min_presence = foreground.settings.learned.min_presence
    found = landmark_persons(cameras, images, evidence, stage, min_presence)
    if not found or (count is not None and len(found) < count):
        return None
    if count is not None:
        found = sorted(found, key=lambda p: (-len(p.views), float(np.nanmedian(p.errors))))
        found = found[:count]
    return sorted(found, key=lambda p: (float(p.centre_xy[0]), float(p.centre_xy[1])))


def _on_the_hull(cameras, mask_map, found) -> list:
    """The persons found from the landmarks with their hull voxels (``find_persons.persons_at``
    on the hull of ``mask_map``), so sizing measures their girth: a ``PersonCandidate`` with
    the landmarks' stature for each who has enough voxels, the person himself (girth 1)
    otherwise or when the hull is empty."""
    from worker.vision.initialisation.find_persons import (
        FindPersonsError,
        consistent_hull,
        persons_at,
    )

    try:
        hull, repair = consistent_hull(cameras, mask_map)
    except FindPersonsError:
        return list(found)
    parts = persons_at(hull, np.array([p.centre_xy for p in found]), repair)
    out = []
    for person, part in zip(found, parts, strict=True):
        if len(part.points) >= MIN_SIZING_VOXELS:
            part.height_m = part.stature_m = person.height_m
            out.append(part)
        else:
            out.append(person)
    return out


def _agree(hull_candidates, found) -> bool:
    """Whether the hull's candidates are the persons found from the landmarks: as many, each
    landmark person's hip centre within MIN_PERSON_SEPARATION_M of a candidate's (Hungarian
    matching on the floor)."""
    from scipy.optimize import linear_sum_assignment

    if len(hull_candidates) != len(found):
        return False
    a = np.array([c.centre_xy for c in hull_candidates])
    b = np.array([p.centre_xy for p in found])
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)
    rows, cols = linear_sum_assignment(d)
    return bool(np.all(d[rows, cols] < MIN_PERSON_SEPARATION_M))


def _hull_or_landmarks(cameras, mask_map, found, count, n_fixed) -> tuple[list, list[str]]:
    """Step 2 when the landmarks found persons: the hull's candidates (and warnings) where
    they agree with them (``_agree``: the paper's sizing from the silhouettes, as without the
    landmarks), else the landmark persons on the hull (``_on_the_hull``), no warning."""
    from worker.vision.initialisation.find_persons import FindPersonsError

    try:
        hull_candidates, warnings = _found_candidates(cameras, mask_map, count, n_fixed)
    except FindPersonsError:
        hull_candidates, warnings = [], []
    if _agree(hull_candidates, found):
        return hull_candidates, warnings
    return _on_the_hull(cameras, mask_map, found), []


def _with_reacquired(mask_map: dict[str, np.ndarray], found) -> dict[str, np.ndarray]:
    """Frame 0's foreground with the masks (soft mask > 0.5) of the persons re-acquired in a
    view (``landmark_persons``) added: the learned union had no one there."""
    out = dict(mask_map)
    for person in found:
        for cam in person.reacquired:
            out[cam] = np.asarray(out[cam], dtype=bool) | (person.evidence[cam].mask > 0.5)
    return out


def _temporal_background_hint(
    bundle: Bundle, learned: LearnedMaskSettings | None = None
) -> str | None:
    """What to do when no person is found in masks made against a temporal background
    (frame 0 without masks, cameras without plates), or None when plates or masks were used.
    learned: the learned-mask settings frame 0's foreground was made with (None: the
    foreground defaults)."""
    if all(bundle.mask_path(cam, 0) is not None for cam in bundle.cameras):
        return None
    without = [cam for cam in bundle.cameras if bundle.background(cam) is None]
    if not without:
        return None
    from worker.vision.foreground.background import DEFAULT_BACKGROUND_SAMPLES, sample_indices

    used = len(sample_indices(bundle.n_frames, DEFAULT_BACKGROUND_SAMPLES))
    mode = (FIND_SILHOUETTE_SETTINGS.learned if learned is None else learned).mode
    learned_part = (
        "the learned person masks found nobody in them (or their models are missing: run "
        "`make models`), so "
        if mode != "off"
        else "so "
    )
    return (
        f"cameras {', '.join(without)} have no plate (backgrounds/<cam>.png); {learned_part}"
        f"their empty scene was estimated from {used} of the sequence's {bundle.n_frames} "
        "frames, and whoever moves little over them is background too: upload empty-scene "
        "plates or a longer sequence"
    )


def _size(candidate, cameras, masks, name: str) -> BodyTemplate:
    from worker.vision.initialisation.landmark_persons import LandmarkPerson
    from worker.vision.initialisation.sizing import size_template, template_of_height

    if isinstance(candidate, LandmarkPerson):
        return template_of_height(candidate.height_m, name=name)
    return size_template(candidate, cameras, masks, name=name)[1]


def _mesh(person: PersonInit, person_id: int, theta: np.ndarray | None = None):
    from worker.vision.initialisation.split import proxy_mesh

    return proxy_mesh(person.template, person.centre_xy, person_id, theta)


def _closest_pair_m(candidates) -> float:
    """Smallest floor distance between two candidates' centres, metres."""
    xy = np.array([c.centre_xy for c in candidates], dtype=np.float64)
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    return float(d[np.triu_indices(len(xy), 1)].min())


def _match_fixed(candidates, fixed: Mapping[str, BodyTemplate]) -> dict[str, int]:
    """Candidate index taken by each fixed template: nearest pelvis on the floor (Hungarian)."""
    from scipy.optimize import linear_sum_assignment

    if not fixed:
        return {}
    names = list(fixed)
    cost = np.array(
        [
            [np.linalg.norm(c.centre_xy - fixed[n].skeleton.positions[0][:2]) for c in candidates]
            for n in names
        ]
    )
    rows, cols = linear_sum_assignment(cost)
    return {names[r]: int(c) for r, c in zip(rows, cols, strict=True)}


def _found_candidates(cameras, mask_map, count: int | None, least: int):
    """The persons of the masks' hull (``find_persons``), split again into one fewer while
    two candidates are closer than MIN_PERSON_SEPARATION_M (never below ``least``). Returns
    (candidates, warnings)."""
    from worker.vision.initialisation.find_persons import consistent_hull, split_hull

    hull, repair = consistent_hull(cameras, mask_map)  # carved once for every count tried
    candidates = split_hull(hull, count, repair)
    warnings = []
    if repair is not None:
        warnings.append(
            "frame 0's foreground masks do not agree through the calibration (their visual "
            f"hull holds no trunk): {repair.describe()} to find the persons; "
            "check the calibration and the camera sync"
        )
    first, closest = len(candidates), None
    while len(candidates) > max(1, least) and (
        (gap := _closest_pair_m(candidates)) < MIN_PERSON_SEPARATION_M
    ):
        closest = gap if closest is None else closest
        candidates = split_hull(hull, len(candidates) - 1, repair)
    if count is not None and len(candidates) < count:
        warnings.append(
            f"persons: {count} asked, but frame 0 holds {len(candidates)}: with {first} the "
            f"closest two stood {closest:.2f} m apart, closer than two persons' trunks can be "
            f"({MIN_PERSON_SEPARATION_M} m), so one person was cut in two; a person who stands "
            f"still all along is background without a plate (backgrounds/<cam>.png); "
            f"{len(candidates)} tracked"
        )
    return candidates, warnings


def initialise_persons(
    bundle: Bundle,
    *,
    persons: str | int = "auto",
    fixed: Mapping[str, BodyTemplate] | None = None,
    settings: FirstPoseSettings | None = None,
    seed: int = 0,
    learned: LearnedMaskSettings | None = None,
) -> tuple[list[PersonInit], list[str]]:
    """Steps 1-4 of the module docstring on frame 0 of ``bundle``.

    persons: "auto" (count found) or the total number of persons (fixed ones included).
    fixed: person name -> template posed at frame 0, for persons that have one.
    learned: how the persons' learned masks enter frame 0's foreground (None: the defaults).
    Returns the initialised (not fixed) persons, named p1, p2, ... skipping fixed names, and
    the warnings (module docstring).
    """
    fixed = dict(fixed or {})
    if persons != "auto" and (not isinstance(persons, int) or persons < max(1, len(fixed))):
        raise InitialisationError(
            f"persons: expected 'auto' or a count >= {max(1, len(fixed))}, got {persons!r}"
        )
    cameras = list(bundle.calibration.cameras)
    foreground = _frame0_foreground(bundle, learned)
    mask_map = foreground.by_camera(0)
    count = None if persons == "auto" else int(persons)
    found = _landmark_candidates(bundle, cameras, foreground, count)
    if found is not None:
        mask_map = _with_reacquired(mask_map, found)
        candidates, warnings = _hull_or_landmarks(cameras, mask_map, found, count, len(fixed))
    else:
        candidates, warnings = _candidates(bundle, cameras, mask_map, count, len(fixed), learned)
    masks = [np.asarray(mask_map[c.name], dtype=bool) for c in cameras]
    todo = _new_persons(candidates, fixed, cameras, mask_map)
    if not todo and not fixed:
        raise InitialisationError("no person found in frame 0")
    if found is not None:
        for person in todo:
            person.landmarks = _projected_landmarks(cameras, person.centre_xy, found)
    images = [bundle.image(c.name, 0) for c in cameras]
    fixed_meshes = [
        _mesh_fixed(t, 200 + k) for k, t in enumerate(fixed.values())
    ]  # ids only tell meshes apart
    settings = FirstPoseSettings() if settings is None else settings

    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        _search_first_poses(todo, fixed_meshes, cameras, images, masks, settings, seed)
        if len(todo) + len(fixed) > 1:
            _refine_together(todo, fixed_meshes, cameras, images, masks, settings, seed)
    return todo, warnings


def _candidates(
    bundle, cameras, mask_map, count, n_fixed, learned: LearnedMaskSettings | None = None
) -> tuple[list, list[str]]:
    """Step 2: the persons' candidates in frame 0's masks, and the warnings; a failure against
    a temporal background says what to do about it."""
    from worker.vision.initialisation.find_persons import FindPersonsError

    try:
        return _found_candidates(cameras, mask_map, count, n_fixed)
    except FindPersonsError as exc:
        hint = _temporal_background_hint(bundle, learned)
        if hint is None:
            raise
        raise FindPersonsError(f"{exc}; {hint}") from exc


def _projected_landmarks(cameras, centre_xy, found) -> list[np.ndarray | None] | None:
    """The landmarks of the person found from the landmarks (``landmark_persons``) whose hip
    centre lies within MIN_PERSON_SEPARATION_M of ``centre_xy`` (2,) m: his triangulated
    landmarks (33, 3) m projected into every camera, (33, 3) px and visibility (1 where
    triangulated, else 0); None when no such person was found."""
    near = [p for p in found if np.linalg.norm(p.centre_xy - centre_xy) < MIN_PERSON_SEPARATION_M]
    if not near:
        return None
    person = min(near, key=lambda p: float(np.linalg.norm(p.centre_xy - centre_xy)))
    points = np.asarray(person.landmarks, dtype=np.float64)
    known = np.all(np.isfinite(points), axis=1)
    out: list[np.ndarray | None] = []
    for camera in cameras:
        marks = np.zeros((len(points), 3))
        if known.any():
            px, depth = camera.project_with_depth(points[known])
            marks[known, :2] = px
            marks[known, 2] = (depth > 0).astype(np.float64)
        out.append(marks)
    return out


def _new_persons(candidates, fixed, cameras, mask_map) -> list[PersonInit]:
    """Step 3: a sized template for every candidate no fixed person took, named p1, p2, ...
    skipping the fixed names; poses still empty."""
    taken = set(_match_fixed(candidates, fixed).values())
    names = (f"p{k}" for k in range(1, 100) if f"p{k}" not in fixed)
    return [
        PersonInit(
            pid=(pid := next(names)),
            centre_xy=np.asarray(c.centre_xy, dtype=np.float64),
            height_m=float(c.height_m),
            template=_size(c, cameras, mask_map, pid),
            theta=np.zeros(0),
        )
        for i, c in enumerate(candidates)
        if i not in taken
    ]


def _search_first_poses(todo, fixed_meshes, cameras, images, masks, settings, seed) -> None:
    """Step 4, first part: every new person's first-frame pose by search, one after the other; the others
    are their posed meshes, or proxies until posed."""
    from worker.vision.initialisation.split import person_views

    for k, person in enumerate(todo):
        others = fixed_meshes + [
            _mesh(o, 1 + j, o.theta if o.theta.size else None) for j, o in enumerate(todo) if j != k
        ]
        sils, occ = person_views(person.template, cameras, masks, person.centre_xy, others)
        result = initial_pose_search(
            person.template,
            cameras,
            images,
            sils,
            person.centre_xy,
            occluded=occ,
            settings=settings,
            seed=seed + k,
            landmarks=person.landmarks,
        )
        person.theta, person.energy = result.theta, result.energy


def _refine_together(todo, fixed_meshes, cameras, images, masks, settings, seed) -> None:
    """Step 4, second part: once more, with everyone posed: each person's pose refined against his views
    split by the others' posed meshes."""
    from worker.vision.initialisation.split import person_views

    rng = np.random.default_rng([seed, 1])
    for k, person in enumerate(todo):
        others = fixed_meshes + [_mesh(o, 1 + j, o.theta) for j, o in enumerate(todo) if j != k]
        sils, occ = person_views(
            person.template, cameras, masks, person.centre_xy, others, theta=person.theta
        )
        marks = person.landmarks or [None] * len(cameras)
        obs = [
            observe(c, s, img, o, landmarks=m)
            for c, s, img, o, m in zip(cameras, sils, images, occ, marks, strict=True)
        ]
        person.theta = refine_pose(person.template, person.theta, obs, settings, rng)


def _mesh_fixed(template: BodyTemplate, person_id: int):
    from worker.vision.render import RenderMesh

    return RenderMesh(
        template.vertices, template.faces, person_id, template.face_parts.astype(np.int16)
    )


def write_initialisation(
    out_dir: Path, found: list[PersonInit], warnings: list[str] | tuple[str, ...] = ()
) -> dict[str, Path]:
    """Step 5: posed templates, then the record. Returns pid -> template path."""
    from worker.vision.body.gltf_writer import template_glb_bytes
    from worker.vision.body.template import rereference
    from worker.vision.files import write_atomic

    out_dir = Path(out_dir)
    paths = {}
    for p in found:
        path = out_dir / TEMPLATES_DIR / f"{p.pid}.glb"
        write_atomic(path, template_glb_bytes(rereference(p.template, p.theta, name=p.pid)))
        paths[p.pid] = path
    record = {
        "persons": {
            p.pid: {
                "template": f"{TEMPLATES_DIR}/{p.pid}.glb",
                "centre_xy_m": [float(x) for x in p.centre_xy],
                "height_m": p.height_m,
                "shape": p.template.metadata.get("shape"),
                "theta": [float(x) for x in p.theta],
                "silhouette_energy": p.energy,
            }
            for p in found
        },
        "warnings": list(warnings),
    }
    write_atomic(out_dir / RECORD_NAME, json.dumps(record, indent=2).encode())
    return paths


def initialisation_warnings(out_dir: Path) -> list[str]:
    """The warnings of a finished initialisation in ``out_dir`` ([] when none or not done)."""
    record = Path(out_dir) / RECORD_NAME
    if not record.is_file():
        return []
    return [str(w) for w in json.loads(record.read_text()).get("warnings", [])]


def load_initialisation(out_dir: Path) -> dict[str, Path] | None:
    """pid -> template path of a finished initialisation in ``out_dir``, or None."""
    record = Path(out_dir) / RECORD_NAME
    if not record.is_file():
        return None
    persons = json.loads(record.read_text())["persons"]
    return {pid: Path(out_dir) / p["template"] for pid, p in persons.items()}


def initialise_bundle(
    bundle_dir: str | Path,
    *,
    persons: str | int = "auto",
    out_dir: str | Path,
    calibration: Calibration | None = None,
    fixed: Mapping[str, Path] | None = None,
    settings: FirstPoseSettings | None = None,
    seed: int = 0,
    size_mismatch: str = "error",
    learned: LearnedMaskSettings | None = None,
) -> dict[str, Path]:
    """Find, size and pose the persons of frame 0 and write their templates (module
    docstring). An ``out_dir`` that already holds a finished initialisation is reused as it
    is (a resumed job does not redo it). fixed: person name -> uploaded template path (posed
    at frame 0). size_mismatch: ``load_bundle``'s ("crop": frames a few pixels larger than
    calibrated are cropped). learned: ``initialise_persons``'. Returns pid -> template path of
    the initialised persons."""
    out_dir = Path(out_dir)
    done = load_initialisation(out_dir)
    if done is not None:
        return done
    from worker.vision.body.gltf_template import load_template

    bundle = load_bundle(bundle_dir, calibration, check_images="first", size_mismatch=size_mismatch)
    fixed_templates = {n: load_template(p, name=n) for n, p in (fixed or {}).items()}
    found, warnings = initialise_persons(
        bundle,
        persons=persons,
        fixed=fixed_templates,
        settings=settings,
        seed=seed,
        learned=learned,
    )
    return write_initialisation(out_dir, found, warnings)
