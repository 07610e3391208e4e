"""``crossing``: persons walking to and fro on straight lines that cross near the centre.

Person k patrols a line through a point near the origin (within
:data:`CROSSING_OFFSET_M`) at heading ``turn + k * 180 deg / K`` (plus a little jitter), from
one end to the other and back, turning on the spot at each end
(:func:`worker.vision.synth.motions_gait.patrol_path`). The lines have different lengths but one
common round-trip time, so the persons walk at different speeds and the whole scene repeats
with that period; each person passes the crossing at its own time, so in the views of the
ring they walk in front of and behind each other (occlusions from several directions).

No interpenetration: the persons' phases are drawn (deterministically by seed) until the
stance centres of every pair keep at least :data:`CROSSING_CLEARANCE_M` apart over a whole
period (so for clips of any length); among the admissible draws the one where the last
person first passes the crossing soonest is taken, so short clips show the crossings.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from worker.vision.body.skeleton import Skeleton
from worker.vision.synth.motions_body import realise
from worker.vision.synth.motions_gait import patrol_path, walk_plan

#: Half-lengths of the persons' lines, metres (person k uses entry k).
CROSSING_HALF_LENGTHS_M = (1.0, 0.9, 0.95)
#: Time of one leg (end to end), seconds, per person; mean speeds follow (0.63-0.72 m/s).
#: Three persons at most: with four, lines 45 degrees apart leave too little room at the ends.
CROSSING_LEG_S = (3.2, 2.5, 2.9)
#: One leg plus one turn on the spot at an end, seconds, the same for everyone (the common
#: round trip is twice this).
CROSSING_HALF_PERIOD_S = 4.8
#: Lines pass within this distance of the origin, metres (an end of one line must stay well
#: away from the other lines: about half-length x sin(angle between lines) - this).
CROSSING_OFFSET_M = 0.06
#: Heading jitter of the lines, radians.
CROSSING_HEADING_JITTER_RAD = np.deg2rad(8.0)
#: Smallest distance between two persons' stance centres at any time, metres (a torso is
#: about 0.3 m deep and 0.4 m wide; swinging arms pass each other).
CROSSING_CLEARANCE_M = 0.5
#: Phase draws tried; sampling step of the clearance check over one period, seconds.
CROSSING_DRAWS = 3000
CROSSING_CHECK_STEP_S = 0.02
#: patrol_path's leg time is |b - a| / speed * this (its easing factor).
_PATROL_EASING = 1.3


class CrossingError(ValueError):
    """Too many persons, or no phases keep them apart."""


def _period_s() -> float:
    return 2.0 * CROSSING_HALF_PERIOD_S


def crossing_lines(k: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The persons' lines: start points a (K, 2), end points b (K, 2) metres, and speeds (K,)
    m/s for :func:`patrol_path` (person j's legs last CROSSING_LEG_S[j])."""
    if not 1 <= k <= len(CROSSING_HALF_LENGTHS_M):
        raise CrossingError(f"crossing: 1 to {len(CROSSING_HALF_LENGTHS_M)} persons, got {k}")
    base = rng.uniform(0.0, np.pi)
    heading = base + np.pi * np.arange(k) / k
    heading += rng.uniform(-1, 1, k) * CROSSING_HEADING_JITTER_RAD
    heading += np.pi * rng.integers(0, 2, k)  # which way each walks first
    direction = np.stack([np.cos(heading), np.sin(heading)], 1)
    angle = rng.uniform(0.0, 2 * np.pi, k)
    offset = CROSSING_OFFSET_M * np.sqrt(rng.uniform(0, 1, k))[:, None]
    mid = offset * np.stack([np.cos(angle), np.sin(angle)], 1)
    half = np.asarray(CROSSING_HALF_LENGTHS_M[:k])[:, None]
    a, b = mid - half * direction, mid + half * direction
    speed = 2.0 * half[:, 0] * _PATROL_EASING / np.asarray(CROSSING_LEG_S[:k])
    return a, b, speed


def _paths(a, b, speed, starts, n: int, fps: float) -> list[tuple[np.ndarray, np.ndarray]]:
    return [
        patrol_path(
            n, fps, a[j], b[j], speed[j], CROSSING_HALF_PERIOD_S - CROSSING_LEG_S[j], starts[j]
        )
        for j in range(len(a))
    ]


def min_pair_distance(centres: Sequence[np.ndarray]) -> float:
    """Smallest distance between any two of the (N, 2+) tracks at the same frame, metres
    (inf for fewer than two)."""
    best = np.inf
    for i in range(len(centres)):
        for j in range(i + 1, len(centres)):
            d = np.linalg.norm(centres[i][:, :2] - centres[j][:, :2], axis=1).min()
            best = min(best, float(d))
    return best


def crossing_phases(a, b, speed, rng: np.random.Generator) -> np.ndarray:
    """Start fractions (K,) for :func:`patrol_path` (module doc: admissible over a whole period,
    the last first pass of the crossing soonest).

    Each person's track over one period is sampled once every CROSSING_CHECK_STEP_S; a phase
    is a whole number of samples, so a draw is a roll of those tracks.
    """
    k = len(a)
    period = _period_s()
    m = int(round(period / CROSSING_CHECK_STEP_S))
    tracks = np.stack([c for c, _ in _paths(a, b, speed, np.zeros(k), m, m / period)])  # (K, m, 2)
    # Samples after the start at which each person passes its line's middle going a -> b.
    mid_sample = np.round(0.5 * np.asarray(CROSSING_LEG_S[:k]) / period * m).astype(int)
    best, best_key = None, None
    for _ in range(CROSSING_DRAWS):
        # Person j passes the middle (a -> b) at sample t_mid[j]: its track starts that much
        # before the middle.
        t_mid = rng.integers(0, m, k)
        t_mid[0] = rng.integers(0, max(1, m // 30))
        shift = (mid_sample - t_mid) % m
        rolled = np.stack([np.roll(tracks[j], -shift[j], axis=0) for j in range(k)])
        if min_pair_distance(list(rolled)) < CROSSING_CLEARANCE_M:
            continue
        key = int((t_mid % (m // 2)).max())  # either way through the middle
        if best_key is None or key < best_key:
            best, best_key = shift / m, key
    if best is None:
        raise CrossingError(
            f"crossing: no phases keep {k} persons {CROSSING_CLEARANCE_M} m apart "
            f"in {CROSSING_DRAWS} draws"
        )
    return best


def crossing(
    skeletons: Sequence[Skeleton], n: int, fps: float, rng: np.random.Generator
) -> list[np.ndarray]:
    """Per person the (n, D) poses of the crossing motion (module doc); deterministic by rng."""
    a, b, speed = crossing_lines(len(skeletons), rng)
    starts = crossing_phases(a, b, speed, rng)
    out = []
    for j, (sk, (centre, yaw)) in enumerate(
        zip(skeletons, _paths(a, b, speed, starts, n, fps), strict=True)
    ):
        person_rng = np.random.default_rng([int(rng.integers(2**31)), j])
        out.append(realise(sk, walk_plan(sk, n, fps, centre, yaw, person_rng)))
    return out
