"""Surface of Troupe's parametric human: a smooth implicit body around the human skeleton,
meshed by marching cubes and remeshed to a closed genus-0 mesh of well-shaped triangles.

The body is a set of primitives placed on the bones of ``human_skeleton(height)`` (reference
A-pose: x = the person's right, y = forward, z = up, metres, feet on z = 0, facing +y):
ellipsoids for head, chest, abdomen, pelvis, calves and hands, tapered capsules ("round
cones") for neck, shoulder girdle, upper and lower arms, thighs and shanks, and rounded boxes
for the feet. Their signed distances (negative inside) are blended with the polynomial smooth
minimum (Quilez, "Smooth minimum", 2013)

    smin_k(a, b) = min(a, b) - k h^2 / 4,   h = max(k - |a - b|, 0) / k,

inside each limb and between each limb and the trunk, but never between two limbs: the body is
the union min_l smin(trunk, limb_l), so arms never fuse with the torso below the armpit and the
legs keep a crotch gap; the surface is then genus 0 for every supported ``BodyShape``.

Marching cubes is scikit-image's (Lewiner et al. 2003); its dense mesh is decimated by Open3D's
quadric edge collapse (Garland & Heckbert 1997) and then remeshed isotropically to the target
vertex count by gpytoolbox (Botsch & Kobbelt 2004: edge splits, collapses, flips, tangential
relaxation, projection back onto the surface), which removes the slivers and the long edges
that decimation leaves. Every result is checked to be one closed, consistently oriented
genus-0 surface (``check_closed_genus0``). The signed distances are written here because no library
offers analytic distance fields of these primitives (formulas after Quilez, "Distance
functions", iquilezles.org).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import cast

import numpy as np
import open3d as o3d
import scipy.sparse as sp
from gpytoolbox import remesh_botsch
from scipy.sparse.csgraph import connected_components
from skimage.measure import marching_cubes

from worker.vision.body.human_skeleton import DEFAULT_HEIGHT_M, human_skeleton
from worker.vision.body.skeleton import Skeleton

# ----------------------------------------------------------------------------- parameters
#: Supported stature range, metres (the mesh is verified closed and genus 0 over it).
MIN_HEIGHT_M, MAX_HEIGHT_M = 1.40, 2.10
#: Supported range of every girth factor and of each product girth * part girth
#: (dimensionless multiples of the default circumferences).
MIN_GIRTH, MAX_GIRTH = 0.75, 1.45
#: Rounding slack on the girth range checks (products of factors), dimensionless.
_RANGE_SLACK = 1e-9
#: Default and allowed vertex counts of the final mesh.
DEFAULT_TARGET_VERTICES = 6000
MIN_TARGET_VERTICES, MAX_TARGET_VERTICES = 3000, 10000

#: Marching-cubes voxel edge as a fraction of the stature (1.75 m -> 7.95 mm).
VOXEL_REL = 1.0 / 220.0
#: Remeshing: decimate marching cubes to this multiple of the target first; Botsch-Kobbelt
#: iterations; V ~ REMESH_DENSITY * area / h^2 (measured); accepted relative error of the
#: vertex count and tries to reach it.
DECIMATE_FACTOR = 2
REMESH_ITERATIONS = 10
REMESH_DENSITY = 1.13
REMESH_COUNT_TOLERANCE = 0.04
REMESH_TRIES = 3
#: Smooth-minimum radii as fractions of the stature: inside a limb, trunk pieces, limb joints.
BLEND_LIMB_REL = 0.015
BLEND_TRUNK_REL = 0.035
BLEND_SHOULDER_REL = 0.03
BLEND_HIP_REL = 0.025
#: Half the smallest gap kept between the inner surfaces of the two legs (crotch gap), as a
#: fraction of the stature (1.75 m -> 17.5 mm).
LEG_HALF_GAP_REL = 0.01

#: Limb / region groups of the primitives (the first-level labelling of the surface).
REGIONS: tuple[str, ...] = ("trunk", "head", "arm_l", "arm_r", "leg_l", "leg_r")


class BodyShapeError(ValueError):
    """A BodyShape parameter is outside the supported range."""


class HumanMeshError(RuntimeError):
    """The generated surface is not a closed manifold of the requested size."""


@dataclass(frozen=True)
class BodyShape:
    """Size parameters of the parametric human.

    height_m: stature, metres (floor to the top of the head), in [MIN_HEIGHT_M, MAX_HEIGHT_M].
    girth: overall girth factor, dimensionless; scales every circumference (cross-section
        radii) of trunk, arms and legs, the neck by its square root; head, hands and feet
        scale with the stature only. At 1.75 m, girth 1.0 measures (on the mesh) chest
        0.85 m (at 0.72 H), waist 0.74 m (0.62 H), hips 0.92 m (0.555 H), thigh 0.48 m,
        calf 0.37 m circumference and 0.064 m^3 volume: a slim build; all circumferences
        scale about linearly with girth (0.8 -> chest 0.68 m, 1.3 -> 1.10 m).
    torso_girth, arm_girth, leg_girth: further factors for the trunk (chest, abdomen, pelvis,
        shoulders), the arms and the legs, multiplied with ``girth``.

    Every factor and every product ``girth * part_girth`` must lie in [MIN_GIRTH, MAX_GIRTH].
    """

    height_m: float = DEFAULT_HEIGHT_M
    girth: float = 1.0
    torso_girth: float = 1.0
    arm_girth: float = 1.0
    leg_girth: float = 1.0

    def __post_init__(self) -> None:
        if not MIN_HEIGHT_M <= self.height_m <= MAX_HEIGHT_M:
            raise BodyShapeError(
                f"height_m: expected in [{MIN_HEIGHT_M}, {MAX_HEIGHT_M}] m, got {self.height_m}"
            )
        for name in ("girth", "torso_girth", "arm_girth", "leg_girth"):
            value = getattr(self, name)
            product = value if name == "girth" else value * self.girth
            lo, hi = MIN_GIRTH - _RANGE_SLACK, MAX_GIRTH + _RANGE_SLACK
            if not (lo <= value <= hi and lo <= product <= hi):
                raise BodyShapeError(
                    f"{name}: expected it and its product with girth in "
                    f"[{MIN_GIRTH}, {MAX_GIRTH}], got {value} (product {product})"
                )

    @property
    def torso_scale(self) -> float:
        return self.girth * self.torso_girth

    @property
    def arm_scale(self) -> float:
        return self.girth * self.arm_girth

    @property
    def leg_scale(self) -> float:
        return self.girth * self.leg_girth


# ----------------------------------------------------------------------------- distances
def _norm(v: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum of two distance fields (module docstring); k metres > 0."""
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - 0.25 * k * h * h


@dataclass(frozen=True)
class Solid:
    """One solid (primitive) of the implicit body.

    kind: "round_cone" (a, b centres, ra, rb radii), "ellipsoid" (centre, radii along the
    columns of frame) or "round_box" (centre, half extents along frame columns, rounding).
    region: index into REGIONS. Lengths in metres, world frame, reference pose.
    """

    name: str
    kind: str
    region: int
    a: np.ndarray
    b: np.ndarray | None = None
    ra: float = 0.0
    rb: float = 0.0
    radii: np.ndarray | None = None
    frame: np.ndarray | None = None  # (3, 3) rotation, columns = local axes in world

    def distance(self, p: np.ndarray) -> np.ndarray:
        """Signed distance (exact or a close bound near the surface) of points p (..., 3)."""
        if self.kind == "round_cone":
            assert self.b is not None  # a round cone has both centres
            return _round_cone(p, self.a, self.b, self.ra, self.rb)
        assert self.frame is not None and self.radii is not None  # ellipsoids and boxes have both
        local = (p - self.a) @ self.frame
        if self.kind == "ellipsoid":
            return _ellipsoid(local, self.radii)
        return _round_box(local, self.radii, self.ra)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned box (lo (3,), hi (3,)) containing the solid, metres."""
        if self.kind == "round_cone":
            assert self.b is not None  # a round cone has both centres
            lo = np.minimum(self.a - self.ra, self.b - self.rb)
            hi = np.maximum(self.a + self.ra, self.b + self.rb)
            return lo, hi
        assert self.frame is not None and self.radii is not None  # ellipsoids and boxes have both
        extent = np.abs(self.frame) @ self.radii
        return self.a - extent, self.a + extent


def _round_cone(p: np.ndarray, a: np.ndarray, b: np.ndarray, r1: float, r2: float) -> np.ndarray:
    """Exact signed distance to the convex hull of the spheres (a, r1) and (b, r2)."""
    ba = b - a
    l2 = float(ba @ ba)
    rr = r1 - r2
    a2 = l2 - rr * rr
    il2 = 1.0 / l2
    pa = p - a
    y = pa @ ba
    z = y - l2
    x2 = np.einsum("...i,...i->...", pa * l2 - y[..., None] * ba, pa * l2 - y[..., None] * ba)
    y2 = y * y * l2
    z2 = z * z * l2
    k = np.sign(rr) * rr * rr * x2
    at_b = np.sign(z) * a2 * z2 > k
    at_a = np.sign(y) * a2 * y2 < k
    side = (np.sqrt(x2 * a2 * il2) + y * rr) * il2 - r1
    return np.where(
        at_b,
        np.sqrt(x2 + z2) * il2 - r2,
        np.where(at_a, np.sqrt(x2 + y2) * il2 - r1, side),
    )


def _ellipsoid(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Ellipsoid distance bound k0 (k0 - 1) / k1 (Quilez), q local (..., 3), r radii (3,)."""
    k0 = _norm(q / r)
    k1 = np.maximum(_norm(q / (r * r)), 1e-12)
    return k0 * (k0 - 1.0) / k1


def _round_box(q: np.ndarray, half: np.ndarray, rounding: float) -> np.ndarray:
    """Exact distance to a box of half extents ``half`` (3,) with edges rounded by
    ``rounding`` (the outer size stays ``half``); q local (..., 3)."""
    d = np.abs(q) - (half - rounding)
    outside = _norm(np.maximum(d, 0.0))
    inside = np.minimum(d.max(axis=-1), 0.0)
    return outside + inside - rounding


# ----------------------------------------------------------------------------- the body
def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _ellipsoid_prim(name, region, centre, radii, frame=None) -> Solid:
    return Solid(
        name=name,
        kind="ellipsoid",
        region=region,
        a=np.asarray(centre, dtype=np.float64),
        radii=np.asarray(radii, dtype=np.float64),
        frame=np.eye(3) if frame is None else np.asarray(frame, dtype=np.float64),
    )


def _cone_prim(name, region, a, b, ra, rb) -> Solid:
    return Solid(
        name=name,
        kind="round_cone",
        region=region,
        a=np.asarray(a, dtype=np.float64),
        b=np.asarray(b, dtype=np.float64),
        ra=float(ra),
        rb=float(rb),
    )


def body_primitives(shape: BodyShape, skeleton: Skeleton) -> list[Solid]:
    """The solids of the body for ``shape``, placed on ``skeleton`` (its reference pose).

    Proportions are fractions of the stature H (values in comments for H = 1.75 m, girth 1).
    """
    H = shape.height_m
    P = {n: skeleton.positions[i] for i, n in enumerate(skeleton.names)}
    prims = _trunk_primitives(shape)
    for side in ("l", "r"):
        prims += _arm_primitives(shape, side, P)
    for side, sx in (("l", -1.0), ("r", 1.0)):
        prims += _leg_primitives(shape, side, sx, P, LEG_HALF_GAP_REL * H)
    return prims


def _trunk_primitives(shape: BodyShape) -> list[Solid]:
    """Head, neck, chest, shoulders, abdomen, pelvis and buttocks (metres, fractions of H)."""
    H = shape.height_m
    ts = shape.torso_scale
    trunk, head = REGIONS.index("trunk"), REGIONS.index("head")
    prims = [
        # Head 0.150 x 0.190 x 0.224 m, top at H; neck circumference ~0.37 m.
        _ellipsoid_prim("head", head, [0, 0.008 * H, 0.936 * H], [0.043 * H, 0.054 * H, 0.064 * H]),
        _cone_prim(
            "neck",
            head,
            [0, -0.004 * H, 0.83 * H],
            [0, 0.004 * H, 0.905 * H],
            0.036 * H * np.sqrt(ts),
            0.031 * H * np.sqrt(ts),
        ),
        # Trunk: chest breadth 0.33 m, depth 0.22 m; abdomen; pelvis breadth 0.33 m.
        _ellipsoid_prim(
            "chest", trunk, [0, 0, 0.74 * H], [0.094 * H * ts, 0.062 * H * ts, 0.10 * H]
        ),
        _cone_prim(
            "shoulders",
            trunk,
            [-0.075 * H, -0.006 * H, 0.808 * H],
            [0.075 * H, -0.006 * H, 0.808 * H],
            0.034 * H * ts,
            0.034 * H * ts,
        ),
        _ellipsoid_prim(
            "abdomen", trunk, [0, 0.004 * H, 0.63 * H], [0.076 * H * ts, 0.056 * H * ts, 0.09 * H]
        ),
        _ellipsoid_prim(
            "pelvis", trunk, [0, -0.006 * H, 0.545 * H], [0.094 * H * ts, 0.063 * H * ts, 0.075 * H]
        ),
    ]
    for sx in (-1.0, 1.0):  # buttocks
        prims.append(
            _ellipsoid_prim(
                "buttock",
                trunk,
                [sx * 0.042 * H, -0.03 * H, 0.515 * H],
                [0.048 * H * ts, 0.042 * H * ts, 0.05 * H],
            )
        )
    return prims


def _arm_primitives(shape: BodyShape, side: str, P: dict[str, np.ndarray]) -> list[Solid]:
    """Deltoid, upper arm, forearm and hand of one side ("l" or "r"), on the shoulder, elbow
    and wrist joints P (metres, reference pose)."""
    H = shape.height_m
    ars = shape.arm_scale
    arm_region = REGIONS.index(f"arm_{side}")
    shoulder, elbow, wrist = (P[f"{n}_{side}"] for n in ("shoulder", "elbow", "wrist"))
    along = _unit(wrist - elbow)
    # Hand plane holds the arm and the forward axis (palms towards the thighs).
    normal = _unit(np.cross(along, [0.0, 1.0, 0.0]))
    hand_frame = np.column_stack([along, [0.0, 1.0, 0.0], normal])
    return [
        _ellipsoid_prim(f"deltoid_{side}", arm_region, shoulder, [0.031 * H * ars] * 3),
        _cone_prim(
            f"upper_arm_{side}", arm_region, shoulder, elbow, 0.028 * H * ars, 0.021 * H * ars
        ),
        _cone_prim(f"forearm_{side}", arm_region, elbow, wrist, 0.021 * H * ars, 0.0155 * H * ars),
        # Hand 0.19 x 0.088 x 0.033 m.
        _ellipsoid_prim(
            f"hand_{side}",
            arm_region,
            wrist + 0.05 * H * along,
            [0.056 * H, 0.025 * H, 0.0095 * H],
            hand_frame,
        ),
    ]


def _leg_primitives(
    shape: BodyShape, side: str, sx: float, P: dict[str, np.ndarray], leg_gap: float
) -> list[Solid]:
    """Thigh, shank, calf and foot of one side (sx: -1 left, +1 right), on the hip, knee and
    ankle joints P (metres, reference pose); the inner leg surfaces stay leg_gap (metres)
    off the midline."""
    H = shape.height_m
    ls = shape.leg_scale
    leg_region = REGIONS.index(f"leg_{side}")
    hip, knee, ankle = (P[f"{n}_{side}"] for n in ("hip", "knee", "ankle"))
    hip_x = abs(hip[0])
    # Inner surfaces of both legs stay leg_gap off the midline (crotch gap).
    r_thigh = 0.047 * H * ls
    thigh_x = max(hip_x + 0.008 * H, r_thigh + leg_gap)
    r_knee = min(0.030 * H * ls, hip_x - leg_gap)
    calf_rx = min(0.030 * H * ls, hip_x - leg_gap)
    return [
        _cone_prim(
            f"thigh_{side}",
            leg_region,
            [sx * thigh_x, -0.004 * H, 0.515 * H],
            knee,
            r_thigh,
            r_knee,
        ),
        _cone_prim(f"shank_{side}", leg_region, knee, ankle, r_knee, 0.019 * H * ls),
        _ellipsoid_prim(
            f"calf_{side}",
            leg_region,
            [sx * hip_x, -0.010 * H, 0.215 * H],
            [calf_rx, 0.032 * H * ls, 0.08 * H],
        ),
        # Foot 0.27 m long (heel 0.06 m behind the ankle), 0.09 m wide, sole on z = 0.
        Solid(
            name=f"foot_{side}",
            kind="round_box",
            region=leg_region,
            a=np.array([sx * hip_x, 0.0425 * H, 0.0205 * H]),
            radii=np.array([0.026 * H, 0.0775 * H, 0.0205 * H]),
            ra=0.016 * H,
            frame=np.eye(3),
        ),
    ]


def _region_fields(shape: BodyShape, prims: list[Solid], evaluate) -> list[np.ndarray]:
    """Blended distance field of every region (index into REGIONS).

    evaluate(prim) -> the primitive's distances at the query points (any array shape).
    Trunk pieces blend with the trunk radius, limb pieces with the limb radius.
    """
    H = shape.height_m
    trunk = REGIONS.index("trunk")
    fields: list[np.ndarray | None] = [None] * len(REGIONS)
    for prim in prims:
        d = evaluate(prim)
        k = (BLEND_TRUNK_REL if prim.region == trunk else BLEND_LIMB_REL) * H
        current = fields[prim.region]
        fields[prim.region] = d if current is None else smooth_min(current, d, k)
    return cast(list[np.ndarray], fields)  # every region has primitives


#: Smooth-min radius (fraction of the stature) with which each limb joins the core.
_LIMB_BLENDS = (
    ("arm_l", BLEND_SHOULDER_REL),
    ("arm_r", BLEND_SHOULDER_REL),
    ("leg_l", BLEND_HIP_REL),
    ("leg_r", BLEND_HIP_REL),
)


def _combine(shape: BodyShape, fields: list[np.ndarray]) -> np.ndarray:
    """Body field: core = smin(trunk, head); then min over limbs of smin(core, limb)."""
    H = shape.height_m
    core = smooth_min(
        fields[REGIONS.index("trunk")], fields[REGIONS.index("head")], BLEND_TRUNK_REL * H
    )
    out = core
    for name, rel in _LIMB_BLENDS:
        out = np.minimum(out, smooth_min(core, fields[REGIONS.index(name)], rel * H))
    return out


def body_distance(shape: BodyShape, points: np.ndarray) -> np.ndarray:
    """Blended signed distance of the implicit body at ``points`` (..., 3) metres, world
    frame, reference pose; negative inside. Returns (...) float64 metres (a bound near the
    surface, not an exact distance in the blends)."""
    points = np.asarray(points, dtype=np.float64)
    if points.shape[-1:] != (3,):
        raise HumanMeshError(f"points: expected shape (..., 3), got {points.shape}")
    prims = body_primitives(shape, human_skeleton(shape.height_m))
    return _combine(shape, _region_fields(shape, prims, lambda prim: prim.distance(points)))


def _grid_field(shape: BodyShape, prims: list[Solid]) -> tuple[np.ndarray, np.ndarray, float]:
    """Body field sampled on a regular grid: (field (nx, ny, nz) float64 metres, origin (3,)
    metres, voxel edge metres), the same blend as ``_region_fields`` + ``_combine``.

    Each primitive is evaluated only inside its bounding box grown by ``trunc`` and blended
    only there; outside, its distance counts as ``trunc``. With trunc >= 2 k (k the largest
    smooth-min radius) this leaves the sign of the blended field, hence the surface, unchanged:
    skipping smin(a, trunc) or clipping a distance to trunc changes values only where they
    exceed trunc - k - k / 4 > 0.
    """
    H = shape.height_m
    voxel = VOXEL_REL * H
    k_max = max(BLEND_TRUNK_REL, BLEND_SHOULDER_REL, BLEND_HIP_REL, BLEND_LIMB_REL) * H
    trunc = 2.0 * k_max + 2.0 * voxel
    lo = np.min([p.bounds()[0] for p in prims], axis=0) - 3.0 * voxel
    hi = np.max([p.bounds()[1] for p in prims], axis=0) + 3.0 * voxel
    n = np.ceil((hi - lo) / voxel).astype(int) + 1
    axes = [lo[i] + voxel * np.arange(n[i]) for i in range(3)]
    trunk = REGIONS.index("trunk")

    fields = [np.full(tuple(n), trunc) for _ in REGIONS]
    boxes = [[n.copy(), np.zeros(3, dtype=int)] for _ in REGIONS]  # index box per region
    for prim in prims:
        p_lo, p_hi = prim.bounds()
        i0 = np.clip(np.floor((p_lo - trunc - lo) / voxel).astype(int), 0, n)
        i1 = np.clip(np.ceil((p_hi + trunc - lo) / voxel).astype(int) + 1, 0, n)
        box = tuple(slice(i0[i], i1[i]) for i in range(3))
        sub = np.stack(np.meshgrid(*(axes[i][box[i]] for i in range(3)), indexing="ij"), -1)
        d = np.minimum(prim.distance(sub), trunc)
        k = (BLEND_TRUNK_REL if prim.region == trunk else BLEND_LIMB_REL) * H
        fields[prim.region][box] = smooth_min(fields[prim.region][box], d, k)
        boxes[prim.region][0] = np.minimum(boxes[prim.region][0], i0)
        boxes[prim.region][1] = np.maximum(boxes[prim.region][1], i1)

    core = smooth_min(fields[trunk], fields[REGIONS.index("head")], BLEND_TRUNK_REL * H)
    out = core.copy()
    for name, rel in _LIMB_BLENDS:
        r = REGIONS.index(name)
        box = tuple(slice(boxes[r][0][i], boxes[r][1][i]) for i in range(3))
        out[box] = np.minimum(out[box], smooth_min(core[box], fields[r][box], rel * H))
    return out, lo, voxel


@dataclass(frozen=True)
class HumanMesh:
    """The generated surface in the reference pose.

    vertices: (V, 3) float64 metres, world frame; faces: (F, 3) int64, counter-clockwise seen
    from outside (outward normals); regions: (V,) int64 index into REGIONS of the body region
    whose solid is nearest each vertex (the primitive of least signed distance).
    """

    vertices: np.ndarray
    faces: np.ndarray
    regions: np.ndarray


def vertex_regions(shape: BodyShape, vertices: np.ndarray) -> np.ndarray:
    """(V,) int64 region (index into REGIONS) of the primitive nearest each vertex (least
    signed distance), vertices (V, 3) metres, reference pose."""
    prims = body_primitives(shape, human_skeleton(shape.height_m))
    d = np.stack([p.distance(vertices) for p in prims], axis=1)  # (V, P)
    return np.array([p.region for p in prims], dtype=np.int64)[np.argmin(d, axis=1)]


def _decimate(vertices: np.ndarray, faces: np.ndarray, n_vertices: int):
    """Quadric edge-collapse decimation (Open3D) to ~n_vertices; a closed genus-0 triangle
    mesh has F = 2 V - 4 faces."""
    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(faces.astype(np.int32))
    )
    mesh = mesh.simplify_quadric_decimation(target_number_of_triangles=2 * n_vertices - 4)
    mesh.remove_unreferenced_vertices()
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.triangles, dtype=np.int64)


def _surface_area(vertices: np.ndarray, faces: np.ndarray) -> float:
    tri = vertices[faces]
    return 0.5 * float(_norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])).sum())


def _remesh(vertices: np.ndarray, faces: np.ndarray, target_vertices: int):
    """Isotropic remeshing (Botsch & Kobbelt 2004, gpytoolbox.remesh_botsch) of the marching
    cubes surface to ~target_vertices well-shaped triangles.

    The dense marching-cubes mesh is first decimated to DECIMATE_FACTOR x the target (faster
    remeshing; quadric decimation keeps the shape but leaves slivers and long edges, which the
    remeshing then removes). The edge length h follows V ~ REMESH_DENSITY A / h^2 (A the area),
    corrected once from the vertex count obtained.
    """
    # Aim so that any count within the tolerance also lies in the allowed range.
    aim = float(
        np.clip(
            target_vertices,
            MIN_TARGET_VERTICES / (1.0 - REMESH_COUNT_TOLERANCE),
            MAX_TARGET_VERTICES / (1.0 + REMESH_COUNT_TOLERANCE),
        )
    )
    v, f = _decimate(vertices, faces, int(DECIMATE_FACTOR * aim))
    h = np.sqrt(REMESH_DENSITY * _surface_area(v, f) / aim)
    for _ in range(REMESH_TRIES):
        out_v, out_f = remesh_botsch(v, f.astype(np.int32), i=REMESH_ITERATIONS, h=h, project=True)
        ratio = len(out_v) / aim
        if abs(ratio - 1.0) <= REMESH_COUNT_TOLERANCE:
            break
        h *= np.sqrt(ratio)
    if not MIN_TARGET_VERTICES <= len(out_v) <= MAX_TARGET_VERTICES:
        raise HumanMeshError(
            f"remeshing gave {len(out_v)} vertices, expected {MIN_TARGET_VERTICES}.."
            f"{MAX_TARGET_VERTICES} (target {target_vertices})"
        )
    return np.asarray(out_v, dtype=np.float64), np.asarray(out_f, dtype=np.int64)


def check_closed_genus0(n_vertices: int, faces: np.ndarray) -> None:
    """Raise HumanMeshError unless faces (F, 3) form one closed, consistently oriented,
    edge-manifold surface of genus 0: every directed edge occurs once and its reverse once,
    no face repeats a vertex, all vertices are used and V - E + F = 2 on one component."""
    faces = np.asarray(faces, dtype=np.int64)
    if (
        np.any(faces[:, 0] == faces[:, 1])
        or np.any(faces[:, 1] == faces[:, 2])
        or np.any(faces[:, 0] == faces[:, 2])
    ):
        raise HumanMeshError("a face repeats a vertex")
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = directed[:, 0] * n_vertices + directed[:, 1]
    reverse = directed[:, 1] * n_vertices + directed[:, 0]
    unique = np.unique(key)
    if len(unique) != len(key):
        raise HumanMeshError("a directed edge occurs twice (non-manifold or inconsistent winding)")
    if not np.all(np.isin(reverse, unique, assume_unique=False)):
        raise HumanMeshError("an edge has no opposite half-edge (the surface has a hole)")
    if len(np.unique(faces)) != n_vertices:
        raise HumanMeshError("unreferenced vertices")
    adjacency = sp.coo_matrix(
        (np.ones(len(directed)), (directed[:, 0], directed[:, 1])), shape=(n_vertices,) * 2
    )
    n_components, _ = connected_components(adjacency, directed=False)
    euler = n_vertices - len(key) // 2 + len(faces)
    if n_components != 1 or euler != 2:
        raise HumanMeshError(
            f"expected one genus-0 surface, got {n_components} component(s), "
            f"Euler characteristic {euler}"
        )


def build_human_mesh(shape: BodyShape, target_vertices: int) -> HumanMesh:
    """Uncached ``human_mesh``: implicit field, marching cubes, decimation, orientation,
    regions. Arrays of the result are read-only."""
    prims = body_primitives(shape, human_skeleton(shape.height_m))
    field, origin, voxel = _grid_field(shape, prims)
    verts, faces, _, _ = marching_cubes(field, level=0.0, spacing=(voxel,) * 3)
    verts = verts.astype(np.float64) + origin
    faces = faces.astype(np.int64)
    verts, faces = _remesh(verts, faces, target_vertices)
    # Orientation: outward normals give a positive signed volume (divergence theorem).
    tri = verts[faces]
    volume = np.einsum("fi,fi->f", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    if volume < 0.0:
        faces = faces[:, ::-1].copy()
    check_closed_genus0(len(verts), faces)
    regions = vertex_regions(shape, verts)
    for a in (verts, faces, regions):
        a.setflags(write=False)
    return HumanMesh(vertices=verts, faces=faces, regions=regions)


_cached_mesh = functools.lru_cache(maxsize=16)(build_human_mesh)


def human_mesh(
    shape: BodyShape | None = None, target_vertices: int = DEFAULT_TARGET_VERTICES
) -> HumanMesh:
    """Closed genus-0 surface of the parametric human (see the module docstring).

    shape: size parameters (default BodyShape()); target_vertices: approximate vertex count of
    the result, in [MIN_TARGET_VERTICES, MAX_TARGET_VERTICES]. Deterministic; results are
    cached per (shape, target_vertices) and returned as fresh copies.
    """
    shape = BodyShape() if shape is None else shape
    if not isinstance(shape, BodyShape):
        raise BodyShapeError(f"shape: expected a BodyShape, got {type(shape).__name__}")
    target_vertices = int(target_vertices)
    if not MIN_TARGET_VERTICES <= target_vertices <= MAX_TARGET_VERTICES:
        raise HumanMeshError(
            f"target_vertices: expected in [{MIN_TARGET_VERTICES}, {MAX_TARGET_VERTICES}], "
            f"got {target_vertices}"
        )
    mesh = _cached_mesh(shape, target_vertices)
    return HumanMesh(
        vertices=mesh.vertices.copy(), faces=mesh.faces.copy(), regions=mesh.regions.copy()
    )
