"""Parametric human template (foundation issue, "Templates (b)"): closed genus-0 mesh of
3k-10k vertices sized by height and girth, 39-DoF skeleton, part labels, bone-heat weights."""

from __future__ import annotations

import time

import numpy as np
import open3d as o3d
import pytest
import trimesh
from PIL import Image

from worker.vision.body.human_mesh import (
    MAX_TARGET_VERTICES,
    MIN_TARGET_VERTICES,
    REGIONS,
    BodyShape,
    BodyShapeError,
    HumanMeshError,
    body_distance,
    build_human_mesh,
    check_closed_genus0,
    human_mesh,
)
from worker.vision.body.human_skeleton import BODY_PARTS
from worker.vision.body.human_template import (
    DEFAULT_PART_COLOR,
    MIN_WEIGHT,
    human_template,
    limit_influences,
)
from worker.vision.body.template import TemplateError

#: Mesh height (z extent) vs requested stature, relative.
HEIGHT_REL_TOL = 0.02
#: Torso width ratio between two girths vs the girth ratio, relative.
GIRTH_RATIO_REL_TOL = 0.10
#: Identity pose reproduces the rest mesh, metres.
REST_POSE_TOL_M = 1e-9
#: Vertices that a knee bend must not move (head, other leg), metres.
UNMOVED_TOL_M = 1e-9
#: Least mean displacement of the bent shank's vertices for a 60 degree knee bend, metres.
SHANK_MOVE_MIN_M = 0.05
#: Rows of the skinning weights sum to one.
WEIGHT_SUM_TOL = 1e-12
#: Largest change of cut weights for a 1e-4 change of the input weights (continuity).
CONTINUITY_STEP_TOL = 1e-3
#: Smallest acceptable triangle angle (degenerate or sliver faces), degrees.
MIN_FACE_ANGLE_DEG = 15.0
#: Slack on part plausibility bounds, as a fraction of the stature.
PART_SLACK_REL = 0.01
#: Mesh vertices lie on the implicit surface within this fraction of the stature.
SURFACE_DISTANCE_REL = 0.005

#: Shapes over the tested range (height 1.5..2.0 m, girth 0.8..1.3) and per-part girths.
RANGE_SHAPES = [
    BodyShape(1.5, 0.8),
    BodyShape(1.5, 1.3),
    BodyShape(2.0, 0.8),
    BodyShape(2.0, 1.3),
    BodyShape(1.6, 0.85),
    BodyShape(1.85, 1.25),
    BodyShape(1.75, 1.0, torso_girth=1.3, arm_girth=0.8, leg_girth=1.1),
]


@pytest.fixture(scope="module")
def template():
    start = time.perf_counter()
    tpl = human_template()
    print(f"human_template() built in {time.perf_counter() - start:.2f} s (uncached)")
    return tpl


def _part_vertices(tpl, part: str) -> np.ndarray:
    return tpl.vertices[tpl.vertex_parts == BODY_PARTS.index(part)]


def _joint(tpl, name: str) -> np.ndarray:
    return tpl.skeleton.positions[tpl.skeleton.index[name]]


# --------------------------------------------------------------------------- topology, size
@pytest.mark.parametrize("shape", RANGE_SHAPES, ids=lambda s: f"{s.height_m}m-g{s.girth}")
def test_mesh_closed_genus0_and_sized(shape):
    start = time.perf_counter()
    mesh = human_mesh(shape)
    print(f"{shape}: {len(mesh.vertices)} vertices in {time.perf_counter() - start:.2f} s")
    assert MIN_TARGET_VERTICES <= len(mesh.vertices) <= MAX_TARGET_VERTICES
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    assert tm.is_watertight
    assert tm.is_winding_consistent
    assert tm.euler_number == 2
    assert len(tm.split(only_watertight=False)) == 1
    assert tm.volume > 0.0
    assert np.degrees(tm.face_angles.min()) > MIN_FACE_ANGLE_DEG
    height = np.ptp(mesh.vertices[:, 2])
    assert abs(height - shape.height_m) <= HEIGHT_REL_TOL * shape.height_m
    assert abs(mesh.vertices[:, 2].min()) <= HEIGHT_REL_TOL * shape.height_m  # on the floor
    # Vertices lie on the implicit body surface.
    distance = body_distance(shape, mesh.vertices)
    assert np.abs(distance).max() < SURFACE_DISTANCE_REL * shape.height_m


@pytest.mark.parametrize("target", [MIN_TARGET_VERTICES, MAX_TARGET_VERTICES])
def test_vertex_count_follows_target(target):
    mesh = human_mesh(BodyShape(1.5, 0.8), target_vertices=target)
    assert MIN_TARGET_VERTICES <= len(mesh.vertices) <= MAX_TARGET_VERTICES
    check_closed_genus0(len(mesh.vertices), mesh.faces)


def test_default_vertex_count(template):
    assert MIN_TARGET_VERTICES <= template.n_vertices <= MAX_TARGET_VERTICES
    assert template.skeleton.n_dof == 39
    assert template.weights.shape == (template.n_vertices, 18)


def test_check_closed_genus0_rejects_open_and_toroidal():
    box = trimesh.creation.box()
    check_closed_genus0(len(box.vertices), box.faces)
    with pytest.raises(HumanMeshError, match="hole"):
        check_closed_genus0(len(box.vertices), box.faces[1:])
    with pytest.raises(HumanMeshError, match="twice"):
        flipped = box.faces.copy()
        flipped[0] = flipped[0, ::-1]
        check_closed_genus0(len(box.vertices), flipped)
    torus = trimesh.creation.torus(1.0, 0.3)
    with pytest.raises(HumanMeshError, match="Euler characteristic 0"):
        check_closed_genus0(len(torus.vertices), torus.faces)


def test_girth_scales_torso_width():
    """Torso breadth at chest height follows the girth factor (0.8 -> 1.3)."""
    widths = []
    for girth in (0.8, 1.3):
        tpl = human_template(BodyShape(2.0, girth))
        chest_z = _joint(tpl, "chest")[2]
        torso = _part_vertices(tpl, "torso")
        band = torso[np.abs(torso[:, 2] - chest_z) < 0.02]
        widths.append(np.ptp(band[:, 0]))
    ratio = widths[1] / widths[0]
    print(f"torso width at chest height: {widths[0]:.3f} m (girth 0.8), {widths[1]:.3f} m (1.3)")
    assert abs(ratio / (1.3 / 0.8) - 1.0) < GIRTH_RATIO_REL_TOL


# --------------------------------------------------------------------------- parts
def test_every_part_present_and_plausible(template):
    H = 1.75
    slack = PART_SLACK_REL * H
    counts = np.bincount(template.vertex_parts, minlength=len(BODY_PARTS))
    assert template.part_names == BODY_PARTS
    assert np.all(counts > 0), dict(zip(BODY_PARTS, counts, strict=True))
    assert _part_vertices(template, "head")[:, 2].min() >= _joint(template, "neck")[2] - slack
    torso = _part_vertices(template, "torso")
    assert torso[:, 2].min() >= _joint(template, "spine")[2] - slack
    assert torso[:, 2].max() <= _joint(template, "neck")[2] + slack
    assert _part_vertices(template, "pelvis")[:, 2].max() <= _joint(template, "spine")[2] + slack
    for side, sign in (("l", -1.0), ("r", 1.0)):
        hand = _part_vertices(template, f"hand_{side}")
        assert np.all(sign * hand[:, 0] > 0.0)
        assert hand[:, 2].max() < _joint(template, f"elbow_{side}")[2]
        assert np.all(sign * hand[:, 0] > sign * _joint(template, f"elbow_{side}")[0])
        upper = _part_vertices(template, f"upper_arm_{side}")
        assert np.all(sign * upper[:, 0] > 0.0)
        lower = _part_vertices(template, f"lower_arm_{side}")
        assert np.all(sign * lower[:, 0] > sign * _joint(template, f"shoulder_{side}")[0])
        thigh = _part_vertices(template, f"thigh_{side}")
        assert np.all(sign * thigh[:, 0] > 0.0)
        assert thigh[:, 2].min() >= _joint(template, f"knee_{side}")[2] - 0.06 * H
        shank = _part_vertices(template, f"shank_{side}")
        assert np.all(sign * shank[:, 0] > 0.0)
        assert shank[:, 2].max() <= _joint(template, f"knee_{side}")[2] + 0.06 * H
        assert shank[:, 2].min() >= _joint(template, f"ankle_{side}")[2] - slack
        foot = _part_vertices(template, f"foot_{side}")
        assert foot[:, 2].max() <= _joint(template, f"ankle_{side}")[2] + 2 * slack
        assert foot[:, 1].max() > _joint(template, f"ankle_{side}")[1] + 0.1 * H  # toes forward


def test_regions_cover_the_limbs(template):
    mesh = human_mesh()
    counts = np.bincount(mesh.regions, minlength=len(REGIONS))
    assert np.all(counts > 0)
    # Left-arm region entirely at negative x, right at positive.
    assert np.all(mesh.vertices[mesh.regions == REGIONS.index("arm_l"), 0] < 0.0)
    assert np.all(mesh.vertices[mesh.regions == REGIONS.index("arm_r"), 0] > 0.0)


# --------------------------------------------------------------------------- skinning
def test_weights_rows_sum_to_one(template):
    w = template.weights
    assert np.all(w >= 0.0)
    assert np.abs(w.sum(axis=1) - 1.0).max() < WEIGHT_SUM_TOL
    assert (w > 0.0).sum(axis=1).max() <= 4
    # Far bones carry nothing: the left knee nothing on the right leg or the head.
    knee_l = template.skeleton.index["knee_l"]
    for part in ("thigh_r", "shank_r", "foot_r", "head"):
        assert np.all(w[template.vertex_parts == BODY_PARTS.index(part), knee_l] == 0.0), part


def test_limit_influences_is_continuous_cut():
    w = np.array([[0.5, 0.3, 0.1, 0.06, 0.04], [0.2] * 5, [0.6, 0.395, 0.005, 0.0, 0.0]])
    out = limit_influences(w, 4, MIN_WEIGHT)
    np.testing.assert_allclose(out[0], np.array([0.46, 0.26, 0.06, 0.02, 0.0]) / 0.8)
    np.testing.assert_allclose(out[1], [1.0, 0.0, 0.0, 0.0, 0.0])  # five-way tie
    np.testing.assert_allclose(out[2], np.array([0.59, 0.385, 0.0, 0.0, 0.0]) / 0.975)
    # Continuity: as the 4th and 5th bones swap rank, both weights pass through zero, so the
    # result moves by O(step) per step (keeping the 4 largest as they are jumps by ~0.05).
    a = np.linspace(0.04, 0.06, 201)
    rows = np.column_stack([np.full_like(a, 0.5), np.full_like(a, 0.3), np.full_like(a, 0.1), a])
    rows = np.column_stack([rows, 0.1 - a])
    out = limit_influences(rows, 4, MIN_WEIGHT)
    assert np.abs(np.diff(out, axis=0)).max() < CONTINUITY_STEP_TOL
    assert np.all(out[100, 3:] == 0.0)


@pytest.mark.parametrize("method", ["dqs", "lbs"])
def test_zero_pose_returns_rest_mesh(template, method):
    posed = template.pose(template.skeleton.zero_pose(), method=method)
    assert np.abs(posed - template.vertices).max() < REST_POSE_TOL_M


def test_knee_bend_moves_shank_not_head(template):
    theta = template.skeleton.zero_pose()
    theta[template.skeleton.dof_slices[template.skeleton.index["knee_l"]]] = np.deg2rad(60.0)
    posed = template.pose(theta)
    moved = np.linalg.norm(posed - template.vertices, axis=1)
    parts = template.vertex_parts
    assert moved[parts == BODY_PARTS.index("shank_l")].mean() > SHANK_MOVE_MIN_M
    assert moved[parts == BODY_PARTS.index("foot_l")].min() > SHANK_MOVE_MIN_M
    for still in ("head", "torso", "shank_r", "foot_r", "hand_l", "hand_r"):
        assert moved[parts == BODY_PARTS.index(still)].max() < UNMOVED_TOL_M, still
    # The shank swings backwards (-y).
    assert (
        posed[parts == BODY_PARTS.index("foot_l"), 1].mean()
        < template.vertices[parts == BODY_PARTS.index("foot_l"), 1].mean()
    )


# --------------------------------------------------------------------------- API
def test_deterministic_and_copies():
    shape = BodyShape(1.6, 0.85)
    a = build_human_mesh(shape, 6000)
    b = human_mesh(shape, 6000)  # cached, built by another call
    assert a.vertices.tobytes() == b.vertices.tobytes()
    assert a.faces.tobytes() == b.faces.tobytes()
    assert np.array_equal(a.regions, b.regions)
    t1 = human_template(shape)
    t1.vertices[:] = 0.0
    t1.weights[:] = 0.0
    t2 = human_template(shape)
    assert np.array_equal(t2.vertices, a.vertices)
    assert np.abs(t2.weights.sum(axis=1) - 1.0).max() < WEIGHT_SUM_TOL


def test_colors_per_part(template):
    red, blue = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)
    tpl = human_template(name="alice", colors={"head": red, "torso": blue})
    assert tpl.name == "alice"
    assert tpl.colors.shape == (tpl.n_vertices, 3)
    parts = tpl.vertex_parts
    assert np.all(tpl.colors[parts == BODY_PARTS.index("head")] == red)
    assert np.all(tpl.colors[parts == BODY_PARTS.index("torso")] == blue)
    assert np.all(tpl.colors[parts == BODY_PARTS.index("foot_l")] == DEFAULT_PART_COLOR)
    assert template.colors is None
    with pytest.raises(TemplateError, match="unknown body parts"):
        human_template(colors={"tail": red})
    with pytest.raises(TemplateError, match="colors\\['head'\\]"):
        human_template(colors={"head": (255, 0, 0)})


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"height_m": 1.0}, "height_m"),
        ({"height_m": 2.5}, "height_m"),
        ({"girth": 0.5}, "girth"),
        ({"girth": 1.3, "torso_girth": 1.3}, "torso_girth"),
        ({"leg_girth": 2.0}, "leg_girth"),
    ],
)
def test_shape_out_of_range_refused(kwargs, field):
    with pytest.raises(BodyShapeError, match=field):
        BodyShape(**kwargs)


def test_target_vertices_out_of_range_refused():
    with pytest.raises(HumanMeshError, match="target_vertices"):
        human_mesh(target_vertices=MIN_TARGET_VERTICES - 1)
    with pytest.raises(HumanMeshError, match="target_vertices"):
        human_mesh(target_vertices=MAX_TARGET_VERTICES + 1)


# --------------------------------------------------------------------------- preview
#: Part colours of the preview, RGB in [0, 1], in BODY_PARTS order.
PREVIEW_PALETTE = np.array(
    [
        [0.93, 0.78, 0.62],  # head
        [0.20, 0.40, 0.80],  # torso
        [0.30, 0.30, 0.30],  # pelvis
        [0.90, 0.20, 0.20],  # upper_arm_l
        [0.20, 0.75, 0.20],  # upper_arm_r
        [0.95, 0.60, 0.10],  # lower_arm_l
        [0.10, 0.70, 0.70],  # lower_arm_r
        [0.90, 0.90, 0.20],  # hand_l
        [0.70, 0.30, 0.90],  # hand_r
        [0.55, 0.25, 0.10],  # thigh_l
        [0.10, 0.35, 0.10],  # thigh_r
        [1.00, 0.50, 0.70],  # shank_l
        [0.50, 0.50, 1.00],  # shank_r
        [0.60, 0.60, 0.60],  # foot_l
        [0.10, 0.10, 0.50],  # foot_r
    ]
)
#: Preview pixel size, metres.
PREVIEW_PIXEL_M = 0.004


def render_orthographic(
    vertices: np.ndarray, faces: np.ndarray, face_colors: np.ndarray, view: str
) -> np.ndarray:
    """(H, W, 3) uint8 orthographic view, "front" (from +y, the person's right on the image
    left) or "side" (from +x, the person's right side), Lambert-shaded face colours."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(vertices.astype(np.float32), faces.astype(np.uint32))
    lo, hi = vertices.min(axis=0) - 0.05, vertices.max(axis=0) + 0.05
    across, depth = (0, 1) if view == "front" else (1, 0)
    u = np.arange(lo[across], hi[across], PREVIEW_PIXEL_M)
    if view == "front":
        u = u[::-1]
    z = np.arange(hi[2], lo[2], -PREVIEW_PIXEL_M)
    uu, zz = np.meshgrid(u, z)
    origin = np.zeros(uu.shape + (3,))
    origin[..., across], origin[..., 2], origin[..., depth] = uu, zz, hi[depth] + 1.0
    direction = np.zeros(3)
    direction[depth] = -1.0
    rays = np.concatenate([origin, np.broadcast_to(direction, origin.shape)], axis=-1)
    hit = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
    face = hit["primitive_ids"].numpy().astype(np.int64)
    valid = np.isfinite(hit["t_hit"].numpy())
    shade = np.clip(-(hit["primitive_normals"].numpy() @ direction), 0.0, 1.0) * 0.7 + 0.3
    image = np.ones(uu.shape + (3,))
    image[valid] = face_colors[face[valid]] * shade[valid, None]
    return (image * 255).round().astype(np.uint8)


def _side_by_side(images: list[np.ndarray], gap: int = 8) -> np.ndarray:
    height = max(im.shape[0] for im in images)
    width = sum(im.shape[1] for im in images) + gap * (len(images) - 1)
    canvas = np.full((height, width, 3), 255, dtype=np.uint8)
    x = 0
    for im in images:
        canvas[height - im.shape[0] :, x : x + im.shape[1]] = im
        x += im.shape[1] + gap
    return canvas


def test_preview_png(artifacts):
    """Front and side views (parts coloured) of a slender 1.60 m, an average 1.75 m and a
    broad 1.85 m person, plus the average one with bent knee, elbow and raised arm."""
    images = []
    for shape in (BodyShape(1.60, 0.85), BodyShape(), BodyShape(1.85, 1.25)):
        tpl = human_template(shape)
        colors = PREVIEW_PALETTE[tpl.face_parts]
        images += [
            render_orthographic(tpl.vertices, tpl.faces, colors, v) for v in ("front", "side")
        ]
    tpl = human_template()
    theta = tpl.skeleton.zero_pose()
    for joint, angles in (("knee_l", [1.0]), ("elbow_r", [1.4]), ("shoulder_l", [0.0, 0.8, 0.0])):
        theta[tpl.skeleton.dof_slices[tpl.skeleton.index[joint]]] = angles
    posed = tpl.pose(theta)
    colors = PREVIEW_PALETTE[tpl.face_parts]
    images += [render_orthographic(posed, tpl.faces, colors, v) for v in ("front", "side")]
    canvas = _side_by_side(images)
    path = artifacts / "human_template.png"
    Image.fromarray(canvas).save(path, optimize=True)
    assert path.stat().st_size > 0
    assert (canvas < 250).any(axis=2).mean() > 0.05  # the bodies cover the image
