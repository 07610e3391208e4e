"""Association of per-view BlazePose persons across calibrated views, by their torsos.

A *member* is one person's landmarks in one view (``PersonEvidence``: 33 landmarks px,
visibility) under one of two labelings: as given, or with left and right swapped
(:data:`FLIP`). BlazePose often gives a person seen from behind the labels of one seen from
the front, so each member's labeling is a free choice, decided by the other views.

Cost of a group of members in distinct views: the torso landmarks (shoulders 11, 12, hips 23,
24) triangulated by weighted DLT (``triangulation.py``, weights the visibility, at least
:data:`MIN_TORSO_WEIGHT`), then in each member's view the median reprojection error of the
four over that member's torso length in px (shoulder centre to hip centre); the group's cost
is the largest of these (dimensionless). A group whose 3D torso is no human torso
(:func:`plausible_torso`: shoulder and hip widths, trunk length, hip height above the floor
z = 0) costs infinity. With two views the error is only the distance to the epipolar lines
(a wrong labeling or a wrong person can pass), so the torso's shape carries the two-view test.

Grouping (:func:`associate`), greedy: every consistent pair (cost <= :data:`MAX_TORSO_COST`,
both relative labelings tried) is grown one member at a time, each time by the member (view,
person, labeling) that keeps the cost lowest while it stays under the bound; of the grown
groups the one with most views, then lowest cost, is kept, its members leave the pool, and the
rest are grown again. So groups of three or more views come first and a two-view pair only
takes members no larger group could use. Two-view groups still need checking against the
other views (``landmark_persons.py``: re-acquisition, then the masks).

Limbs (:data:`LIMBS`): BlazePose also swaps the labels of one limb pair on its own (the legs
of a lunge seen from the side), so once a group is formed its arms' and its legs' labels are
chosen per member (``Association.settle_limbs``): of the relative swaps, the one whose limb
landmarks triangulate with the least reprojection error; left is the limb whose first joint
(elbow, knee) lies nearer the left root (shoulder, hip).

The labeling of a group is relative to its first member; :func:`orient` fixes it with the
face: with ``up`` the shoulders' centre minus the hips' and ``right`` the right shoulder minus
the left, ``forward = up x right`` points the way the person faces, and the face's centre
(:data:`FACE`: nose, eyes, mouth) lies in front of the shoulders' centre. If it lies behind,
every member's labeling is swapped.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from worker.vision.cameras import Camera
from worker.vision.initialisation.triangulation import Triangulation, triangulate_robust
from worker.vision.learned import LANDMARK_NAMES, PersonEvidence

#: The torso landmarks: left and right shoulder, left and right hip.
TORSO = (11, 12, 23, 24)
#: The face: nose, eyes (inner, centre, outer), mouth corners; the ears are beside the head.
FACE = (0, 1, 2, 3, 4, 5, 6, 9, 10)
#: Members of a lower pose presence do not decide a group's orientation (:func:`orient`) when
#: two others can (a re-acquired person's landmarks may be loose).
ORIENT_MIN_PRESENCE = 0.5
#: Left/right swap of the 33 BlazePose landmarks (a permutation, its own inverse).
FLIP = np.array(
    [
        LANDMARK_NAMES.index(n.replace("left", "#").replace("right", "left").replace("#", "right"))
        for n in LANDMARK_NAMES
    ]
)
#: A torso landmark weighs at least this in the DLT (occluded hips still have a position).
MIN_TORSO_WEIGHT = 0.2
#: Largest group cost (median torso reprojection error / torso length in px), dimensionless.
MAX_TORSO_COST = 0.2
#: A human torso, metres: shoulder width, hip width (landmark to landmark), trunk length
#: (shoulder centre to hip centre), hip centre height above the floor z = 0.
SHOULDER_WIDTH_M = (0.18, 0.60)
HIP_WIDTH_M = (0.10, 0.45)
TRUNK_LENGTH_M = (0.30, 0.80)
HIP_HEIGHT_M = (0.30, 1.40)
#: Limb labels are searched exhaustively for groups of at most this many views.
MAX_LIMB_SEARCH_VIEWS = 8
#: In the 33-landmark triangulation a view whose error exceeds this fraction of its torso
#: length is dropped for that landmark (``triangulation.triangulate_robust``).
OUTLIER_TORSO_FRACTION = 0.25


#: The limbs whose left and right labels BlazePose swaps on their own: landmarks of the left
#: limb, then of the right one (the arms: elbow, wrist, pinky, index, thumb; the legs: knee,
#: ankle, heel, foot index).
LIMBS: dict[str, tuple[tuple[int, ...], tuple[int, ...]]] = {
    "arms": ((13, 15, 17, 19, 21), (14, 16, 18, 20, 22)),
    "legs": ((25, 27, 29, 31), (26, 28, 30, 32)),
}
#: A limb's landmarks attach to the torso at these (left, right) landmarks: shoulders, hips.
LIMB_ROOTS = {"arms": (11, 12), "legs": (23, 24)}


@dataclass(frozen=True)
class Member:
    """One person in one view: camera index, the view's person key, his labeling swapped or
    not (``flipped``), and the limbs whose labels are swapped once more on their own."""

    view: int
    key: Hashable
    flipped: bool = False
    limbs: frozenset[str] = frozenset()


def permutation(flipped: bool, limbs: frozenset[str] = frozenset()) -> np.ndarray:
    """(33,) int: the landmark order of a labeling: :data:`FLIP` when ``flipped``, then each
    limb of ``limbs`` swapped left for right."""
    order = FLIP.copy() if flipped else np.arange(len(FLIP))
    for name in limbs:
        left, right = (list(side) for side in LIMBS[name])
        order[left], order[right] = order[right].copy(), order[left].copy()
    return order


def labelled(evidence: PersonEvidence, member: Member) -> tuple[np.ndarray, np.ndarray]:
    """(landmarks (33, 2) px, visibility (33,)) of ``evidence`` under ``member``'s labeling."""
    if not member.flipped and not member.limbs:
        return evidence.landmarks, evidence.visibility
    order = permutation(member.flipped, member.limbs)
    return evidence.landmarks[order], evidence.visibility[order]


def torso_length_px(landmarks: np.ndarray) -> float:
    """Shoulder centre to hip centre, px, of landmarks (33, 2) (labeling-independent)."""
    return float(np.linalg.norm(landmarks[[11, 12]].mean(0) - landmarks[[23, 24]].mean(0)))


def plausible_torso(points: np.ndarray) -> bool:
    """Whether the torso points (4, 3) m (:data:`TORSO` order) form a standing person's."""
    if not np.all(np.isfinite(points)):
        return False
    shoulders = np.linalg.norm(points[0] - points[1])
    hips = np.linalg.norm(points[2] - points[3])
    trunk = np.linalg.norm(points[:2].mean(0) - points[2:].mean(0))
    hip_z = points[2:, 2].mean()
    return bool(
        SHOULDER_WIDTH_M[0] <= shoulders <= SHOULDER_WIDTH_M[1]
        and HIP_WIDTH_M[0] <= hips <= HIP_WIDTH_M[1]
        and TRUNK_LENGTH_M[0] <= trunk <= TRUNK_LENGTH_M[1]
        and HIP_HEIGHT_M[0] <= hip_z <= HIP_HEIGHT_M[1]
    )


@dataclass(frozen=True)
class Group:
    """One person across views: members (distinct views), the cost (module docstring) and the
    33 landmarks triangulated (``Triangulation`` over ``cameras`` of :class:`Association`,
    views without a member unused)."""

    members: tuple[Member, ...]
    cost: float
    landmarks: Triangulation

    @property
    def views(self) -> tuple[int, ...]:
        return tuple(sorted(m.view for m in self.members))

    @property
    def points(self) -> np.ndarray:
        """(33, 3) float64 world metres (NaN where fewer than 2 views took part)."""
        return self.landmarks.points


class Association:
    """The persons of V calibrated views, to be grouped (module docstring).

    cameras: the V views. persons: per view (same order), person key -> evidence (only the
    persons found: pose presence checked by the caller).
    """

    def __init__(
        self,
        cameras: Sequence[Camera],
        persons: Sequence[Mapping[Hashable, PersonEvidence]],
    ) -> None:
        if len(cameras) != len(persons):
            raise ValueError(f"{len(cameras)} cameras, {len(persons)} views of persons")
        self.cameras = list(cameras)
        self.persons = [dict(p) for p in persons]

    def evidence(self, member: Member) -> PersonEvidence:
        return self.persons[member.view][member.key]

    def add(self, view: int, key: Hashable, evidence: PersonEvidence) -> None:
        """One more person in a view (e.g. re-acquired there)."""
        self.persons[view][key] = evidence

    def remove(self, view: int, key: Hashable) -> None:
        """A person out of a view again."""
        del self.persons[view][key]

    # -- costs ------------------------------------------------------------------------------

    def _stack(self, members: Sequence[Member], which: Sequence[int] | slice, floor: float):
        v = len(self.cameras)
        index = np.arange(33)[which] if isinstance(which, slice) else np.asarray(which)
        n = len(index)
        pixels = np.full((v, n, 2), np.nan)
        weights = np.zeros((v, n))
        for m in members:
            landmarks, visibility = labelled(self.evidence(m), m)
            pixels[m.view] = landmarks[index]
            weights[m.view] = np.maximum(visibility[index], floor)
        return pixels, weights

    def torso(self, members: Sequence[Member]) -> tuple[float, np.ndarray]:
        """(cost, torso points (4, 3) m) of a group (module docstring); cost inf when the torso
        is implausible."""
        pixels, weights = self._stack(members, TORSO, MIN_TORSO_WEIGHT)
        tri = triangulate_robust(self.cameras, pixels, weights, np.inf)
        if not plausible_torso(tri.points):
            return float("inf"), tri.points
        cost = 0.0
        for m in members:
            length = max(torso_length_px(self.evidence(m).landmarks), 1.0)
            cost = max(cost, float(np.median(tri.errors[m.view])) / length)
        return (cost if np.isfinite(cost) else float("inf")), tri.points

    def cost(self, members: Sequence[Member]) -> float:
        return self.torso(members)[0]

    def landmarks(self, members: Sequence[Member]) -> Triangulation:
        """The 33 landmarks of a group triangulated (weights the visibility), a view dropped per
        landmark where its error exceeds :data:`OUTLIER_TORSO_FRACTION` of its torso length."""
        pixels, weights = self._stack(members, slice(None), 0.0)
        limit = np.full(len(self.cameras), np.inf)
        for m in members:
            limit[m.view] = OUTLIER_TORSO_FRACTION * torso_length_px(self.evidence(m).landmarks)
        return triangulate_robust(self.cameras, pixels, weights, limit)

    def group(self, members: Sequence[Member]) -> Group:
        """The group of these members: oriented (:func:`orient`), its limbs' labels settled
        (:meth:`settle_limbs`), its landmarks triangulated."""
        members = self.settle_limbs(orient(self, tuple(members)))
        return Group(members, self.cost(members), self.landmarks(members))

    def _limb_error(self, members: Sequence[Member], name: str) -> float:
        """Sum over the members' views of the median reprojection error of a limb pair's
        landmarks over the torso length (weights the visibility)."""
        which = [*LIMBS[name][0], *LIMBS[name][1]]
        pixels, weights = self._stack(members, which, 0.05)
        tri = triangulate_robust(self.cameras, pixels, weights, np.inf)
        total = 0.0
        for m in members:
            length = max(torso_length_px(self.evidence(m).landmarks), 1.0)
            total += float(np.nanmedian(tri.errors[m.view])) / length
        return total if np.isfinite(total) else float("inf")

    def settle_limbs(self, members: tuple[Member, ...]) -> tuple[Member, ...]:
        """Each limb pair's labels per member (module docstring): of the 2^(n-1) relative
        swaps of n members the one of least reprojection error (:meth:`_limb_error`), and of it
        and its complement the one whose left limb starts nearer the left root (shoulder,
        hip) than the right limb does."""
        n = len(members)
        if n < 2 or n > MAX_LIMB_SEARCH_VIEWS:
            return members
        for name in LIMBS:
            best = None
            for bits in range(2 ** (n - 1)):
                trial = tuple(
                    replace(m, limbs=m.limbs ^ {name}) if (bits >> k) & 1 else m
                    for k, m in enumerate(members[1:])
                )
                trial = (members[0], *trial)
                error = self._limb_error(trial, name)
                if best is None or error < best[1]:
                    best = (trial, error)
            assert best is not None  # bits 0 (no swap) is always tried
            members = best[0]
            if self._limb_sides_swapped(members, name):
                members = tuple(replace(m, limbs=m.limbs ^ {name}) for m in members)
        return members

    def _limb_sides_swapped(self, members: Sequence[Member], name: str) -> bool:
        first = (LIMBS[name][0][0], LIMBS[name][1][0])  # elbows, knees
        which = [*LIMB_ROOTS[name], *first]
        pixels, weights = self._stack(members, which, 0.05)
        p = triangulate_robust(self.cameras, pixels, weights, np.inf).points
        if not np.all(np.isfinite(p)):
            return False
        kept = np.linalg.norm(p[2] - p[0]) + np.linalg.norm(p[3] - p[1])
        swapped = np.linalg.norm(p[3] - p[0]) + np.linalg.norm(p[2] - p[1])
        return bool(swapped < kept)

    # -- grouping ---------------------------------------------------------------------------

    def _all_members(self) -> list[tuple[int, Hashable]]:
        return [(v, k) for v, persons in enumerate(self.persons) for k in persons]

    def grow(
        self, members: tuple[Member, ...], pool: Sequence[tuple[int, Hashable]]
    ) -> tuple[tuple[Member, ...], float]:
        """Add members from ``pool`` (view, key) one at a time, each time the (member,
        labeling) of lowest cost while it stays <= MAX_TORSO_COST. Returns (members, cost)."""
        cost = self.cost(members)
        while True:
            taken = {m.view for m in members}
            best = None
            for view, key in pool:
                if view in taken:
                    continue
                for flipped in (False, True):
                    trial = (*members, Member(view, key, flipped))
                    c = self.cost(trial)
                    if c <= MAX_TORSO_COST and (best is None or c < best[1]):
                        best = (trial, c)
            if best is None:
                return members, cost
            members, cost = best

    def pairs(self, pool: Sequence[tuple[int, Hashable]]) -> list[tuple[tuple[Member, ...], float]]:
        """Every consistent pair of ``pool``'s members (distinct views, both relative
        labelings), with its cost."""
        found: list[tuple[tuple[Member, ...], float]] = []
        for i, (va, ka) in enumerate(pool):
            for vb, kb in pool[i + 1 :]:
                if va == vb:
                    continue
                for flipped in (False, True):
                    pair = (Member(va, ka), Member(vb, kb, flipped))
                    c = self.cost(pair)
                    if c <= MAX_TORSO_COST:
                        found.append((pair, c))
        return found

    def associate(self) -> list[Group]:
        """The groups of the views' persons (module docstring), most views first."""
        pool = self._all_members()
        groups: list[Group] = []
        while True:
            grown = [self.grow(pair, pool) for pair, _ in self.pairs(pool)]
            if not grown:
                return groups
            members, _ = min(grown, key=lambda g: (-len(g[0]), g[1]))
            groups.append(self.group(members))
            used = {(m.view, m.key) for m in members}
            pool = [p for p in pool if p not in used]


def orient(association: Association, members: tuple[Member, ...]) -> tuple[Member, ...]:
    """The members with every labeling swapped when the group's face lies behind its
    shoulders (module docstring); unchanged when it cannot be triangulated. Only the members
    of pose presence >= :data:`ORIENT_MIN_PRESENCE` decide, when there are two."""
    sure = tuple(m for m in members if association.evidence(m).score >= ORIENT_MIN_PRESENCE)
    deciding = sure if len(sure) >= 2 else members
    pixels, weights = association._stack(deciding, [*TORSO, *FACE], MIN_TORSO_WEIGHT)
    points = triangulate_robust(association.cameras, pixels, weights, np.inf).points
    if not np.all(np.isfinite(points)):
        return members
    shoulders = points[:2].mean(0)
    up = shoulders - points[2:4].mean(0)
    forward = np.cross(up, points[1] - points[0])  # right shoulder (12) minus left (11)
    if float(np.dot(points[4:].mean(0) - shoulders, forward)) >= 0:
        return members
    return tuple(replace(m, flipped=not m.flipped) for m in members)


def associate(
    cameras: Sequence[Camera], persons: Sequence[Mapping[Hashable, PersonEvidence]]
) -> list[Group]:
    """The groups of the views' persons (module docstring): cameras (V,), persons per view."""
    return Association(cameras, persons).associate()
