"""Foreground that no part of the model explains, and the limb chain that should explain it.

The contour energy of eq. (3) and the misalignment test of eq. (5) pair *model* outline
vertices with image contour points, so a limb that the local optimisation folded inside the
torso's outline looks aligned: its vertices are hidden, the torso's outline is where the
image contour is. Its true pixels (an arm raised beside the head, say) are still in the
person's silhouette F_c, but no projected body part covers them.

Per view, the unexplained foreground is

    U_c = open(F_c \\ dilate(B_c, r), 3 x 3)

with B_c the model's z-buffer raster and r = ``margin_px``; the opening drops one-pixel slivers
along a slightly misfitting outline. A view counts when U_c holds at least
``min_view_fraction`` of Z_F (eq. (8)).

In 3D, the voxels (side ``voxel_m``) of a box around the model grown by ``reach_m`` are kept
when they lie in the person's visual hull (inside F_c, or on another person's pixels O_c, in
every view they project into; inside F_c itself in at least ``min_own_fraction`` of them, so
that the space hidden behind the other person is not taken for the person), inside U_c in at
least ``min_views`` views, and at least ``min_model_distance_m`` from every model vertex.
Their 26-connected components of at least ``min_volume_m3`` are the unexplained volumes.

Each volume goes to a limb chain that is lost for it. The chains are the kinematic paths that
end in a leaf of the optimised skeleton (arms, legs: ``limb_chains``), each from its first
joint with three DoF. A chain reaches a volume when the volume's centroid lies within the
chain's length (plus ``reach_slack_m``) of its first joint (and, for a leg, below it); it is
lost for the volume when its end joint lies farther than ``lost_limb_distance_m`` from it (a
limb near its evidence is the local optimisation's and eq. (5)'s to correct; in contact, the
volumes near the limbs hold the other person's mislabelled pixels as often as the limb's own).
Of the lost chains that reach it, the one with the nearest first joint takes it.

The chain is then misaligned (eq. (5)'s labelling, Algorithm 1), and the particle
initialisation of Sec. 4.1.2 gets hypotheses that put the chain's end joint into the volume
(``reach_hypotheses``: inverse kinematics of the chain's DoF, one per target voxel drawn from
the volume, farther voxels more often). Not in the paper.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from worker.vision.body.skeleton import Skeleton
from worker.vision.render import RenderMesh
from worker.vision.render.raster import raster_layers
from worker.vision.tracking.observations import ViewObservation
from worker.vision.tracking.settings import UnexplainedSettings

#: Full joint: a chain starts at its first joint with at least this many DoF.
FULL_JOINT_DOF = 3
#: Weight of the pull towards the local pose in the inverse kinematics, per radian (against
#: metres of end-joint distance): keeps the other chain DoF near where they were.
IK_REGULARISATION = 0.02


@dataclass(frozen=True)
class LimbChain:
    """A kinematic path from a full joint to a leaf of the optimised skeleton.

    joints: (k,) joint indices from the first (three DoF) joint down to the end joint.
    dofs: (h,) indices into Theta of those joints' DoF. length_m: the sum of the chain's
    bone lengths below its first joint, metres (at the reference pose). hanging: the chain
    hangs from the root joint, through joints without DoF at most (a leg).
    """

    joints: np.ndarray
    dofs: np.ndarray
    length_m: float
    hanging: bool = False

    @property
    def base(self) -> int:
        return int(self.joints[0])

    @property
    def end(self) -> int:
        return int(self.joints[-1])


@dataclass(frozen=True)
class UnexplainedVolume:
    """One connected unexplained volume and the chain that takes it.

    points: (P, 3) float64 voxel centres, metres, world. chain: index into the chains list,
    or -1 when no chain reaches it.
    """

    points: np.ndarray
    chain: int


@dataclass(frozen=True)
class Unexplained:
    """What the model leaves unexplained in one frame for one person.

    view_fractions: (C,) |U_c| / Z_F per view. volumes: the unexplained volumes.
    chains: the skeleton's limb chains.
    """

    view_fractions: np.ndarray
    volumes: list[UnexplainedVolume]
    chains: list[LimbChain]


def limb_chains(skeleton: Skeleton) -> list[LimbChain]:
    """The limb chains of the skeleton (module docstring): for every leaf of the optimised
    skeleton (joints with DoF; frozen rig joints have none) the path up to the last branching
    joint, started at its first joint with three DoF; paths without one are left out."""
    n = skeleton.n_joints
    parents = np.asarray(skeleton.parents)
    active = np.array([skeleton.joints[j].n_dof > 0 for j in range(n)])
    # active descendants per joint (a frozen joint passes its children's on)
    active_children: list[list[int]] = [[] for _ in range(n)]
    for j in range(n):
        if not active[j]:
            continue
        p = int(parents[j])
        while p >= 0 and not active[p] and p != 0:
            p = int(parents[p])
        if p >= 0:
            active_children[p].append(j)
    rest = skeleton.joint_positions(skeleton.zero_pose())
    chains: list[LimbChain] = []
    for leaf in range(1, n):
        if not active[leaf] or active_children[leaf]:
            continue
        path = [leaf]
        j = leaf
        while True:
            p = int(parents[j])
            while p > 0 and not active[p]:
                p = int(parents[p])
            if p <= 0 or len(active_children[p]) != 1:
                break
            path.append(p)
            j = p
        path.reverse()
        full = [k for k, joint in enumerate(path) if skeleton.joints[joint].n_dof >= FULL_JOINT_DOF]
        if not full:
            continue
        joints = np.array(path[full[0] :], dtype=np.int64)
        dofs = np.concatenate(
            [np.arange(skeleton.dof_slices[j].start, skeleton.dof_slices[j].stop) for j in joints]
        ).astype(np.int64)
        if joints.size < 2:
            continue
        length = float(np.linalg.norm(np.diff(rest[joints], axis=0), axis=1).sum())
        p = int(parents[joints[0]])
        while p > 0 and not active[p]:
            p = int(parents[p])
        chains.append(LimbChain(joints, dofs, length, hanging=p == 0))
    return chains


def model_coverage(
    observations: Sequence[ViewObservation], vertices: np.ndarray, faces: np.ndarray
) -> list[np.ndarray]:
    """B_c per view: (H, W) bool, the pixels the projected model covers (z-buffer raster of
    worker.vision.render.raster at full resolution). vertices: (V, 3) metres, world. faces:
    (F, 3) int64."""
    layers = raster_layers([o.camera for o in observations], [RenderMesh(vertices, faces, 1)])
    return [np.asarray(layer.person) > 0 for layer in layers]


def unexplained_masks(
    observations: Sequence[ViewObservation],
    vertices: np.ndarray,
    faces: np.ndarray,
    margin_px: int,
) -> list[np.ndarray]:
    """U_c per view: (H, W) bool, silhouette pixels that the model, grown by margin_px, does
    not cover, opened by a 3 x 3 square (module docstring)."""
    r = max(int(margin_px), 1)
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    square = np.ones((3, 3), np.uint8)
    out = []
    for obs, coverage in zip(
        observations, model_coverage(observations, vertices, faces), strict=True
    ):
        covered = cv2.dilate(coverage.astype(np.uint8), disk)
        u = (obs.silhouette & ~covered.astype(bool)).astype(np.uint8)
        out.append(cv2.morphologyEx(u, cv2.MORPH_OPEN, square).astype(bool))
    return out


def _voxel_grid(vertices: np.ndarray, reach_m: float, voxel_m: float):
    """Voxel centres (N, 3) of the model's box grown by reach_m, and the grid shape."""
    low = vertices.min(axis=0) - reach_m
    high = vertices.max(axis=0) + reach_m
    shape = np.maximum(np.ceil((high - low) / voxel_m).astype(int), 1)
    axes = [low[k] + (np.arange(shape[k]) + 0.5) * voxel_m for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return grid, tuple(int(s) for s in shape)


def _hull_and_votes(
    observations: Sequence[ViewObservation],
    masks: Sequence[np.ndarray],
    points: np.ndarray,
    voxel_m: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N,) bool: inside F_c or O_c in every view the point projects into; (N,) int: views
    where it is in U_c; (N,) float: the fraction of those views where it is in F_c itself. Both masks are grown by half a voxel's projected size (at the
    points' median depth), so that a limb thinner than two voxels keeps its voxels."""
    hull = np.ones(len(points), dtype=bool)
    votes = np.zeros(len(points), dtype=np.int64)
    own = np.zeros(len(points), dtype=np.int64)
    seen = np.zeros(len(points), dtype=np.int64)
    for obs, u in zip(observations, masks, strict=True):
        cam = obs.camera
        px, depth = cam.project_with_depth(points)
        front = depth > 0
        if not front.any():
            continue
        r = int(np.ceil(0.5 * voxel_m * float(cam.K[0, 0]) / float(np.median(depth[front]))))
        disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        mine = cv2.dilate(obs.silhouette.astype(np.uint8), disk).astype(bool)
        body = mine
        if obs.occluded is not None:
            body = mine | cv2.dilate(obs.occluded.astype(np.uint8), disk).astype(bool)
        grown = cv2.dilate(u.astype(np.uint8), disk).astype(bool)
        ix = np.round(px).astype(np.int64)
        inside = (
            front
            & (ix[:, 0] >= 0)
            & (ix[:, 0] < cam.width)
            & (ix[:, 1] >= 0)
            & (ix[:, 1] < cam.height)
        )
        x, y = ix[inside, 0], ix[inside, 1]
        keep = np.ones(len(points), dtype=bool)
        keep[inside] = body[y, x]
        hull &= keep
        hit = np.zeros(len(points), dtype=bool)
        hit[inside] = grown[y, x]
        votes += hit
        seen += inside
        own[np.flatnonzero(inside)[mine[y, x]]] += 1
    return hull, votes, own / np.maximum(seen, 1)


def assign_chain(
    chains: Sequence[LimbChain],
    joints: np.ndarray,
    points: np.ndarray,
    slack_m: float,
    lost_m: float,
) -> int:
    """The chain that takes a volume of voxel centres points (P, 3) metres, given the posed
    joint positions (J, 3) metres: of the lost chains that reach it, the one with the nearest
    first joint; -1 when there is none (module docstring)."""
    centroid = points.mean(axis=0)
    tree = cKDTree(points)
    best, best_distance = -1, np.inf
    for k, chain in enumerate(chains):
        d = float(np.linalg.norm(centroid - joints[chain.base]))
        if d > chain.length_m + slack_m:
            continue
        if chain.hanging and centroid[2] > joints[chain.base, 2]:
            continue  # a leg does not reach above its hip
        if float(tree.query(joints[chain.end])[0]) < lost_m:
            continue  # its end is near the volume: not lost
        if d < best_distance:
            best, best_distance = k, d
    return best


def find_unexplained(
    skeleton: Skeleton,
    theta: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    observations: Sequence[ViewObservation],
    settings: UnexplainedSettings,
    chains: Sequence[LimbChain] | None = None,
) -> Unexplained:
    """The unexplained foreground of one person at pose theta (D,), whose posed surface is
    vertices (V, 3) metres (faces (F, 3)): per-view fractions and the 3D volumes with their
    chains (module docstring)."""
    chains = list(limb_chains(skeleton) if chains is None else chains)
    vertices = np.asarray(vertices, dtype=np.float64)
    masks = unexplained_masks(observations, vertices, faces, settings.margin_px)
    fractions = np.array(
        [u.sum() / max(obs.silhouette_area, 1) for u, obs in zip(masks, observations, strict=True)]
    )
    counted = fractions >= settings.min_view_fraction
    volumes: list[UnexplainedVolume] = []
    if counted.sum() < settings.min_views:
        return Unexplained(fractions, volumes, chains)
    masks = [u if c else np.zeros_like(u) for u, c in zip(masks, counted, strict=True)]
    grid, shape = _voxel_grid(vertices, settings.reach_m, settings.voxel_m)
    hull, votes, own = _hull_and_votes(observations, masks, grid, settings.voxel_m)
    keep = hull & (votes >= settings.min_views) & (own >= settings.min_own_fraction)
    if keep.any():
        far, _ = cKDTree(vertices).query(
            grid[keep], distance_upper_bound=settings.min_model_distance_m
        )
        idx = np.flatnonzero(keep)
        keep[idx[np.isfinite(far)]] = False
    labels, n = ndimage.label(keep.reshape(shape), structure=np.ones((3, 3, 3)))
    if n == 0:
        return Unexplained(fractions, volumes, chains)
    labels = labels.reshape(-1)
    sizes = np.bincount(labels, minlength=n + 1)
    min_voxels = settings.min_volume_m3 / settings.voxel_m**3
    joints = skeleton.joint_positions(theta)
    for k in np.flatnonzero(sizes >= min_voxels):
        if k == 0:
            continue
        points = grid[labels == k]
        chain = assign_chain(
            chains, joints, points, settings.reach_slack_m, settings.lost_limb_distance_m
        )
        volumes.append(UnexplainedVolume(points, chain))
    return Unexplained(fractions, volumes, chains)


def _chain_ik(
    skeleton: Skeleton,
    theta: np.ndarray,
    chain: LimbChain,
    target: np.ndarray,
    start: np.ndarray,
) -> np.ndarray:
    """The chain's DoF (h,) that bring its end joint nearest the target (3,) metres, from
    start (h,), within the joint limits, the other DoF at theta (D,) (scipy least squares:
    distance, plus IK_REGULARISATION times the change from start)."""
    low = skeleton.lower_limits[chain.dofs]
    high = skeleton.upper_limits[chain.dofs]
    pose = np.asarray(theta, dtype=np.float64).copy()

    def residual(x: np.ndarray) -> np.ndarray:
        pose[chain.dofs] = x
        end = skeleton.joint_positions(pose)[chain.end]
        return np.concatenate([end - target, IK_REGULARISATION * (x - start)])

    high = np.maximum(high, low + 1e-6)  # least squares needs lower < upper
    x0 = np.clip(start, low + 1e-9, high - 1e-9)
    fit = least_squares(residual, x0, bounds=(low, high), max_nfev=60, x_scale=1.0)
    return np.asarray(fit.x)


def reach_hypotheses(
    skeleton: Skeleton,
    theta: np.ndarray,
    unexplained: Unexplained,
    count: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """Up to ``count`` poses (K, D) that move each assigned chain's end joint into its
    volume (inverse kinematics towards voxels drawn from the volume, the probability of a
    voxel growing with its distance from the chain's first joint); (0, D) without volumes."""
    theta = np.asarray(theta, dtype=np.float64)
    assigned = [v for v in unexplained.volumes if v.chain >= 0]
    if not assigned or count <= 0:
        return np.zeros((0, theta.size))
    joints = skeleton.joint_positions(theta)
    out = []
    per = max(1, count // len(assigned))
    for volume in assigned:
        chain = unexplained.chains[volume.chain]
        d = np.linalg.norm(volume.points - joints[chain.base], axis=1)
        reachable = d <= chain.length_m
        pts = volume.points[reachable] if reachable.any() else volume.points
        w = np.linalg.norm(pts - joints[chain.base], axis=1) ** 2
        w = w / w.sum() if w.sum() > 0 else None
        picks = rng.choice(len(pts), size=per, p=w)
        for i, p in enumerate(picks):
            # every other start from a random pose of the chain, for the other IK branches
            start = theta[chain.dofs]
            if i % 2:  # joint limits may be infinite (a rig's): at most half a turn away
                low = np.maximum(skeleton.lower_limits[chain.dofs], start - np.pi)
                high = np.minimum(skeleton.upper_limits[chain.dofs], start + np.pi)
                start = rng.uniform(low, high)
            pose = theta.copy()
            pose[chain.dofs] = _chain_ik(skeleton, theta, chain, pts[p], start)
            out.append(pose)
    return np.array(out[:count]).reshape(-1, theta.size)


__all__ = [
    "LimbChain",
    "Unexplained",
    "UnexplainedVolume",
    "assign_chain",
    "find_unexplained",
    "limb_chains",
    "model_coverage",
    "reach_hypotheses",
    "unexplained_masks",
]
