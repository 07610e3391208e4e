"""Motions for the synthetic data generator: ``troupe synth --motion NAME``.

:func:`make_motion` returns, per person, a (n_frames, D) sequence of pose vectors Theta of
that person's skeleton (:func:`worker.vision.body.human_skeleton.human_skeleton`), relative to its
reference pose (the A-pose at the origin facing +y); world frame z up, metres. The bundle
writer takes frame 0 as each template's pose.

Motions (all deterministic by seed; feet on the floor, within the joint limits):

* ``walk``: everyone walks round one circle about the origin (radius 0.9-1.2 m), evenly
  spaced, stepping with planted feet, arms swinging against the legs.
* ``dance``: everyone dances on a spot of a ring round the origin: turning, knee bounce on a
  beat, hip sway, arm waves; amplitudes and rates differ per person.
* ``hug``, ``push``, ``wrestle``, ``arms_crossing``: close-contact scripts for persons 0 and 1
  (:mod:`worker.vision.synth.motions_contact`).
* ``crossing``: one to three persons walk to and fro on straight lines that cross near the
  centre, at different speeds and headings, passing in front of and behind each other in the
  views; torso centres stay apart (:mod:`worker.vision.synth.motions_crossing`).
* ``salsa``: the CMU salsa pair (subjects 60 lead and 61 follow, trial 10) retargeted from
  BVH (:mod:`worker.vision.synth.retarget`) for persons 0 and 1. With one person, that person
  dances the leader's part alone (subject 60), centred on the origin.

In the two-person motions, persons 2 and 3 (if asked for) walk back and forth in front of and
behind the pair, crossing the views. Each scene is turned about z by a random angle.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from worker.vision.body.skeleton import Skeleton
from worker.vision.synth import motions_contact
from worker.vision.synth.bvh import BvhMotion, read_bvh
from worker.vision.synth.motions_body import realise
from worker.vision.synth.motions_crossing import crossing
from worker.vision.synth.motions_gait import (
    WALK_SPEED_M_S,
    circle_path,
    dance_plan,
    patrol_path,
    walk_plan,
)
from worker.vision.synth.motions_pose import lowest_foot_height, translate_root, turn_about_origin
from worker.vision.synth.retarget import retarget_bvh_group

#: Names accepted by ``troupe synth --motion`` (new ones go last: the index seeds the rng).
MOTIONS: tuple[str, ...] = (
    "walk",
    "dance",
    "hug",
    "push",
    "wrestle",
    "arms_crossing",
    "salsa",
    "crossing",
)
#: Motions scripted for exactly two main persons (others walk past).
PAIR_MOTIONS = ("hug", "push", "wrestle", "arms_crossing", "salsa")
#: Pair motions that one person can perform alone (the salsa leader's part).
SOLO_PAIR_MOTIONS = ("salsa",)
MAX_PERSONS = 4
#: Radius of the walking circle, metres (drawn per seed in this range).
WALK_RADIUS_M = (0.9, 1.2)
#: Radius of the ring of dance spots for 2, 3, 4 dancers, metres.
DANCE_RING_M = {1: 0.0, 2: 0.5, 3: 0.6, 4: 0.7}
#: Passers-by in two-person motions: lines at +-PASSER_LINE_Y_M, from -x to +x, metres.
PASSER_LINE_Y_M = 1.1
PASSER_HALF_LENGTH_M = 1.0
PASSER_TURN_S = 2.4
#: The CMU salsa take (BVH, Y up, 120 Hz) in the shared test data, and where its playback
#: starts, seconds: after the performers' approach from 2.5 m apart and a capture glitch of
#: the leader (2.5-3 s), when they dance close together (then to 10 s, then backwards).
SALSA_FILES = (
    "beemsoft__webxr-handtracking-playground/public/shared/bvh/60/60_10_scaled.bvh",
    "beemsoft__webxr-handtracking-playground/public/shared/bvh/61/61_10_scaled.bvh",
)
SALSA_START_S = 3.8
#: Environment variable naming the test-data folder that holds SALSA_FILES (default: the
#: repository's tests/data, which ships them, else ../shared/testdata beside the repository).
TESTDATA_ENV = "TROUPE_TESTDATA"


class MotionError(ValueError):
    """Unknown motion name or an impossible request (too few or too many persons)."""


def testdata_roots() -> list[Path]:
    """Where third-party test data is looked for, in order: TESTDATA_ENV when set, the
    repository's tests/data, then ../shared/testdata beside the repository."""
    env = os.environ.get(TESTDATA_ENV)
    repo = Path(__file__).resolve().parents[3]  # worker/vision/synth/motions.py
    return ([Path(env)] if env else []) + [
        repo / "tests" / "data",
        repo.parent / "shared" / "testdata",
    ]


def testdata_dir() -> Path:
    """Folder of the third-party test data that holds the salsa take (see TESTDATA_ENV)."""
    roots = testdata_roots()
    if os.environ.get(TESTDATA_ENV):
        return roots[0]
    shipped, shared = roots
    return shipped if all((shipped / name).is_file() for name in SALSA_FILES) else shared


def salsa_takes(count: int) -> list[BvhMotion]:
    """The first ``count`` performers of the CMU salsa take (leader, follower), read from
    ``testdata_dir()``. Raises MotionError naming the files when they are not there."""
    paths = [testdata_dir() / f for f in SALSA_FILES[:count]]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise MotionError(
            f"salsa needs the CMU BVH files, not found: {missing} "
            f"(set {TESTDATA_ENV} to the test-data folder)"
        )
    return [read_bvh(p) for p in paths]


def _rng(name: str, seed: int, person: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), MOTIONS.index(name), person])


# --------------------------------------------------------------------------- solo
def _walk(skeletons: Sequence[Skeleton], n: int, fps: float, seed: int) -> list[np.ndarray]:
    rng = _rng("walk", seed, 99)
    radius = rng.uniform(*WALK_RADIUS_M)
    direction = rng.choice([-1.0, 1.0])
    start = rng.uniform(0, 2 * np.pi)
    out = []
    for k, sk in enumerate(skeletons):
        a0 = start + 2 * np.pi * k / len(skeletons)
        centre, yaw = circle_path(n, fps, radius, a0, direction, WALK_SPEED_M_S)
        out.append(realise(sk, walk_plan(sk, n, fps, centre, yaw, _rng("walk", seed, k))))
    return out


def _dance(skeletons: Sequence[Skeleton], n: int, fps: float, seed: int) -> list[np.ndarray]:
    rng = _rng("dance", seed, 99)
    ring = DANCE_RING_M[len(skeletons)]
    start = rng.uniform(0, 2 * np.pi)
    out = []
    for k, sk in enumerate(skeletons):
        a = start + 2 * np.pi * k / len(skeletons)
        spot = ring * np.array([np.cos(a), np.sin(a)])
        # Face the middle of the ring (or a random way when alone), then turn freely.
        yaw0 = np.arctan2(spot[0], -spot[1]) if ring > 0 else rng.uniform(0, 2 * np.pi)
        plan = dance_plan(sk, n, fps, spot, yaw0, _rng("dance", seed, k))
        out.append(realise(sk, plan))
    return out


def _passers(
    name: str, skeletons: Sequence[Skeleton], n: int, fps: float, seed: int
) -> list[np.ndarray]:
    """Persons 2 and 3 of a pair motion: walk to and fro in front of / behind the pair."""
    out = []
    for k, sk in enumerate(skeletons, start=2):
        rng = _rng(name, seed, k)
        y = -PASSER_LINE_Y_M if k == 2 else PASSER_LINE_Y_M
        a = np.array([-PASSER_HALF_LENGTH_M, y])
        b = np.array([PASSER_HALF_LENGTH_M, y])
        if k == 3:
            a, b = b, a
        # Start early in one of the two walks (not mid-turn), so short clips show walking.
        start = rng.choice([0.0, 0.5]) + rng.uniform(0.0, 0.1)
        centre, yaw = patrol_path(n, fps, a, b, WALK_SPEED_M_S, PASSER_TURN_S, start)
        out.append(realise(sk, walk_plan(sk, n, fps, centre, yaw, rng)))
    return out


# --------------------------------------------------------------------------- salsa
def _salsa(skeletons: Sequence[Skeleton], n: int, fps: float, seed: int) -> list[np.ndarray]:
    del seed  # the mocap take is what it is; the scene turn and passers use the seed
    # One skeleton: the leader alone (retargeted on its own, so centred on the origin).
    motions = salsa_takes(len(skeletons))
    results = retarget_bvh_group(motions, skeletons, fps=fps, n_frames=n, start_s=SALSA_START_S)
    out = []
    for sk, res in zip(skeletons, results, strict=True):
        # The capture's floor is a little off for the follower: put the median lowest foot
        # point of the take on z = 0 (a constant shift, the performers' contacts are kept).
        dz = -float(np.median(lowest_foot_height(sk, res.theta)))
        out.append(translate_root(sk, res.theta, np.array([0.0, 0.0, dz])))
    return out


# --------------------------------------------------------------------------- registry
_PAIR_SCRIPTS: dict[str, Callable] = {
    "hug": motions_contact.hug,
    "push": motions_contact.push,
    "wrestle": motions_contact.wrestle,
    "arms_crossing": motions_contact.arms_crossing,
}


def make_motion(
    name: str, skeletons: Sequence[Skeleton], n_frames: int, fps: float, seed: int
) -> list[np.ndarray]:
    """Per person, the (n_frames, D) pose sequence of motion ``name`` (see the module doc).

    skeletons: one per person (1 to 4; the pair motions need at least 2).
    fps: frames per second. seed: the same seed gives the same numbers.
    """
    if name not in MOTIONS:
        raise MotionError(f"unknown motion {name!r}; choose one of {', '.join(MOTIONS)}")
    k = len(skeletons)
    if not 1 <= k <= MAX_PERSONS:
        raise MotionError(f"motion {name!r}: 1 to {MAX_PERSONS} persons, got {k}")
    if name in PAIR_MOTIONS and name not in SOLO_PAIR_MOTIONS and k < 2:
        raise MotionError(f"motion {name!r} needs at least 2 persons, got {k}")
    if int(n_frames) < 1 or not fps > 0:
        raise MotionError(f"need n_frames >= 1 and fps > 0, got {n_frames} and {fps}")
    n = int(n_frames)
    if name == "walk":
        return _walk(skeletons, n, fps, seed)
    if name == "dance":
        return _dance(skeletons, n, fps, seed)
    if name == "crossing":
        return crossing(skeletons, n, fps, _rng(name, seed, 0))
    if name == "salsa":
        pair = _salsa(skeletons[:2], n, fps, seed)  # the leader alone when k == 1
    else:
        pair = _PAIR_SCRIPTS[name](skeletons[:2], n, fps, _rng(name, seed, 0))
    everyone = pair + _passers(name, skeletons[2:], n, fps, seed)
    turn = _rng(name, seed, 98).uniform(-np.pi, np.pi)
    return [turn_about_origin(sk, th, turn) for sk, th in zip(skeletons, everyone, strict=True)]
