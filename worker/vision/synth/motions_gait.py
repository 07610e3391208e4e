"""Solo motions as body plans: walking along a path, dancing on the spot, and the angle
vocabulary the scripted motions share.

Angle conventions of :func:`worker.vision.body.human_skeleton.human_skeleton` used here (all joint
frames are world-aligned in the reference pose, so a DoF is a rotation about a body axis):

* shoulder.0 (about x): + swings the arm forward (flexion); shoulder.1 (about y): + lowers the
  right arm and raises the left one, so ``arm_raise`` flips the sign per side; elbow.0: +
  flexes; the reference arm is 45 degrees below the horizontal (A-pose).
* spine.0 (about x): + bends the trunk backwards; spine.1: + leans it to the person's right
  ... (about y); spine.2 / chest.0 (about z): + turns the chest to the left.
* neck.0: + tilts the head back; neck.2: + turns it to the left.
"""

from __future__ import annotations

import numpy as np

from worker.vision.body.skeleton import Skeleton
from worker.vision.synth.motions_body import SWING_FRACTION, BodyPlan, smootherstep
from worker.vision.synth.motions_pose import facing_yaw, stature

#: Walking speed, metres per second, and stride period of a 1.75 m person, seconds (scales
#: with the square root of stature, like a pendulum leg).
WALK_SPEED_M_S = 0.8
WALK_STRIDE_S = 1.05
REFERENCE_STATURE_M = 1.75
#: Arm swing amplitude of a walk, radians (shoulder flexion), and the arms' abduction while
#: walking relative to the A-pose (negative: lowered towards the body).
WALK_ARM_SWING_RAD = np.deg2rad(18.0)
WALK_ARM_RAISE_RAD = np.deg2rad(-33.0)
WALK_ELBOW_RAD = np.deg2rad(15.0)


Angles = dict[str, np.ndarray]


def stride_period(skeleton: Skeleton) -> float:
    """Stride period (seconds) for this person's size."""
    return WALK_STRIDE_S * np.sqrt(stature(skeleton) / REFERENCE_STATURE_M)


def add(angles: Angles, name: str, values: np.ndarray | float, n: int) -> None:
    """angles[name] += values (created as zeros of length n)."""
    angles[name] = angles.get(name, np.zeros(n)) + np.broadcast_to(values, (n,))


def arm(
    angles: Angles,
    side: str,
    n: int,
    *,
    raise_: np.ndarray | float = 0.0,
    flex: np.ndarray | float = 0.0,
    twist: np.ndarray | float = 0.0,
    elbow: np.ndarray | float = 0.0,
) -> None:
    """Add arm angles: raise (abduction from the A-pose, + up), flex (+ forward), twist about
    the vertical (+ turns the arm inwards across the body), elbow flexion (radians)."""
    sign = 1.0 if side == "l" else -1.0
    add(angles, f"shoulder_{side}.1", sign * np.asarray(raise_, float), n)
    add(angles, f"shoulder_{side}.0", flex, n)
    add(angles, f"shoulder_{side}.2", -sign * np.asarray(twist, float), n)
    add(angles, f"elbow_{side}.0", elbow, n)


def speed_profile(centre: np.ndarray, fps: float) -> np.ndarray:
    """(N,) speed of a planar path (N, 2), metres per second, centred differences."""
    if len(centre) < 2:
        return np.zeros(len(centre))
    return np.linalg.norm(np.gradient(centre, axis=0), axis=1) * fps


def walking_upper_body(
    angles: Angles, n: int, fps: float, speed: np.ndarray, period_s: float, offset_s: float
) -> None:
    """Arm swing opposite to the legs, elbows, and a slight pelvis-chest counter twist.

    The right foot swings forward during [offset + k T, offset + (k + SWING_FRACTION) T], so
    the left arm is furthest forward when that step lands.
    """
    t = np.arange(n) / fps
    amount = np.clip(speed / WALK_SPEED_M_S, 0.0, 1.2)
    land = offset_s + SWING_FRACTION * period_s
    phase = 2 * np.pi * (t - land) / period_s
    swing = WALK_ARM_SWING_RAD * amount * np.cos(phase)  # + : left arm forward
    for side, sign in (("l", 1.0), ("r", -1.0)):
        arm(
            angles,
            side,
            n,
            raise_=WALK_ARM_RAISE_RAD,
            flex=sign * swing,
            elbow=WALK_ELBOW_RAD + 0.5 * WALK_ELBOW_RAD * amount * (1 + sign * np.cos(phase)),
        )
    add(angles, "spine.2", -0.06 * amount * np.cos(phase), n)
    add(angles, "spine.0", -0.04 * amount, n)


# --------------------------------------------------------------------------- paths
def circle_path(
    n: int, fps: float, radius: float, start_angle: float, direction: float, speed: float
) -> tuple[np.ndarray, np.ndarray]:
    """Walk around the origin: stance centres (N, 2) metres and headings (N,) radians."""
    t = np.arange(n) / fps
    a = start_angle + direction * speed * t / radius
    centre = radius * np.stack([np.cos(a), np.sin(a)], 1)
    tangent = direction * np.stack([-np.sin(a), np.cos(a)], 1)
    return centre, facing_yaw(tangent)


def patrol_path(
    n: int,
    fps: float,
    a: np.ndarray,
    b: np.ndarray,
    speed: float,
    turn_s: float,
    start: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Walk from point a to point b (2,) and back, turning on the spot at each end.

    A leg takes |b - a| / speed seconds (eased in and out), a turn ``turn_s``; ``start`` in
    [0, 1) is the fraction of the round trip done at frame 0. Returns centres (N, 2), yaw (N,).
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    # Smootherstep easing peaks at 1.875x the mean speed: this leg time keeps the peak at
    # about 1.45x ``speed`` and the mean at 0.77x.
    leg = np.linalg.norm(b - a) / speed * 1.3
    cycle = 2 * (leg + turn_s)
    t = (np.arange(n) / fps + start * cycle) % cycle
    heading_ab = float(facing_yaw(b - a))
    centre = np.empty((n, 2))
    yaw = np.empty(n)
    for i, ti in enumerate(t):
        if ti < leg:
            u = smootherstep(ti / leg)
            centre[i], yaw[i] = a + u * (b - a), heading_ab
        elif ti < leg + turn_s:
            centre[i] = b
            yaw[i] = heading_ab + np.pi * smootherstep((ti - leg) / turn_s)
        elif ti < 2 * leg + turn_s:
            u = smootherstep((ti - leg - turn_s) / leg)
            centre[i], yaw[i] = b + u * (a - b), heading_ab + np.pi
        else:
            centre[i] = a
            yaw[i] = heading_ab + np.pi + np.pi * smootherstep((ti - 2 * leg - turn_s) / turn_s)
    return centre, np.unwrap(yaw)


def walk_plan(
    skeleton: Skeleton,
    n: int,
    fps: float,
    centre: np.ndarray,
    yaw: np.ndarray,
    rng: np.random.Generator,
) -> BodyPlan:
    """Body plan for walking along a given path (stance centres (N, 2) and headings (N,))."""
    period = stride_period(skeleton) * rng.uniform(0.95, 1.05)
    offset = rng.uniform(0, period)
    angles: Angles = {}
    speed = speed_profile(centre, fps)
    walking_upper_body(angles, n, fps, speed, period, offset)
    add(angles, "neck.0", rng.uniform(-0.05, 0.1), n)
    return BodyPlan(fps, centre, yaw, angles=angles, step_period_s=period, step_offset_s=offset)


# --------------------------------------------------------------------------- dance
def dance_plan(
    skeleton: Skeleton, n: int, fps: float, spot: np.ndarray, yaw0: float, rng: np.random.Generator
) -> BodyPlan:
    """Dancing around ``spot`` (2,): turning, knee bounce to a beat, swaying hips, arm waves.

    Every amplitude, rate and phase is drawn from ``rng``, so each person dances differently.
    """
    t = np.arange(n) / fps
    beat = rng.uniform(1.6, 2.2)  # beats per second (96..132 bpm)
    w = 2 * np.pi * beat
    ph = rng.uniform(0, 2 * np.pi, size=8)
    # Turning: a steady turn plus a swing, and a slow drift of the stance around the spot.
    turn_rate = rng.choice([-1.0, 1.0]) * rng.uniform(0.25, 0.6)  # rad/s
    yaw = yaw0 + turn_rate * t + 0.35 * np.sin(w / 4 * t + ph[0])
    drift = rng.uniform(0.05, 0.15)
    centre = np.asarray(spot, float) + drift * np.stack(
        [np.sin(0.4 * t + ph[1]), np.sin(0.3 * t + ph[2])], 1
    )
    # Knee bounce on the beat (pelvis lowered), sideways hip sway every other beat.
    bounce = rng.uniform(0.02, 0.05)
    squat = bounce * 0.5 * (1 - np.cos(w * t + ph[3]))
    sway = rng.uniform(0.03, 0.07) * np.sin(w / 2 * t + ph[4])
    angles: Angles = {}
    add(angles, "spine.1", -1.5 * sway, n)
    add(angles, "spine.2", 0.25 * np.sin(w / 4 * t + ph[5]), n)
    add(angles, "chest.0", 0.1 * np.sin(w / 2 * t + ph[5]), n)
    add(angles, "neck.0", 0.1 * np.sin(w * t + ph[6]), n)
    add(angles, "neck.2", -0.2 * np.sin(w / 4 * t + ph[5]), n)
    # Arm waves: raise and elbow in quadrature, the two arms half a wave apart (per seed).
    lift = rng.uniform(0.5, 1.1)
    wave = w / 2
    gap = rng.uniform(0.6, 1.0) * np.pi
    for side, off in (("l", 0.0), ("r", gap)):
        p = wave * t + ph[7] + off
        arm(
            angles,
            side,
            n,
            raise_=lift * (0.5 + 0.5 * np.sin(p)),
            flex=0.35 + 0.3 * np.sin(p + 1.0),
            elbow=0.5 + 0.45 * np.sin(p + np.pi / 2),
        )
    return BodyPlan(
        fps,
        centre,
        yaw,
        tilt=sway,
        squat=squat,
        angles=angles,
        step_period_s=rng.uniform(0.8, 1.0),
        step_offset_s=rng.uniform(0, 0.5),
    )
