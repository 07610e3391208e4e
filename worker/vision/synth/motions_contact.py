"""Close-contact two-person motions: hug, push, wrestle, arms crossing.

Each is a script of timed phases (:class:`Timeline`). The two bodies are first realised from
body plans (:mod:`worker.vision.synth.motions_body`: stepping feet, legs by IK, scripted trunk and
arms); then the arms that touch the partner are solved by IK onto targets fixed in the
partner's chest frame (:func:`partner_frame`), blended in and out along arcs around the
partner's torso (:func:`arc_blend`) so that a hand never cuts through the partner's body.

Layout before the scene's random turn: person 0 ("A") stands at -x facing +x, person 1 ("B")
at +x facing -x; ``d`` is the distance between their stance centres.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from worker.vision.body.skeleton import Skeleton
from worker.vision.synth.motions_body import BodyPlan, arm_points, reach, realise, smootherstep
from worker.vision.synth.motions_gait import Angles, add, arm, stride_period
from worker.vision.synth.motions_pose import stature

#: Most a script is sped up to fit a short clip; shorter clips show a window of it instead.
MAX_SPEEDUP = 2.0
#: Chest half-depth as a fraction of stature (radius of the trunk in :func:`torso_clearance`).
CHEST_HALF_DEPTH_FRACTION = 0.065
#: Torso-centre distance of an embrace, metres (range drawn per seed).
HUG_TORSO_DISTANCE_M = (0.27, 0.33)
#: Stance-centre distance in an embrace, metres: feet must stay clear of the partner's.
HUG_STANCE_DISTANCE_M = 0.58
#: Sideways offset of each person (to its own left) in an embrace, metres.
HUG_SIDE_STEP_M = 0.06
#: Wrestlers take this long (seconds) to bend in and take hold at the start of a clip.
WRESTLE_ENGAGE_S = 1.0
#: One reach-hold-return cycle of arms_crossing, seconds.
CROSS_PERIOD_S = 3.0


# --------------------------------------------------------------------------- timeline
@dataclass
class Timeline:
    """Phases (name, nominal seconds, stretchable) laid over a clip of n frames at fps.

    A longer clip lengthens the stretchable phases; a shorter one plays the script faster, up
    to :data:`MAX_SPEEDUP`, beyond which the clip is a window that ends where the ``key``
    phase ends (so short clips still show the contact).
    """

    phases: Sequence[tuple[str, float, bool]]
    n: int
    fps: float
    key: str | None = None

    def __post_init__(self) -> None:
        durations = np.array([d for _, d, _ in self.phases], dtype=np.float64)
        stretch = np.array([s for _, _, s in self.phases], dtype=bool)
        nominal = durations.sum()
        clip = max(self.n - 1, 1) / self.fps
        offset = 0.0
        if clip >= nominal:
            extra = clip - nominal
            if stretch.any():
                durations[stretch] += extra * durations[stretch] / durations[stretch].sum()
            else:
                durations *= clip / nominal
        elif clip >= nominal / MAX_SPEEDUP:
            durations *= clip / nominal
        else:
            durations /= MAX_SPEEDUP
            if self.key is not None:
                ends = np.cumsum(durations)
                k = [p[0] for p in self.phases].index(self.key)
                offset = max(0.0, ends[k] - clip)
        self.starts = np.concatenate([[0.0], np.cumsum(durations)[:-1]])
        self.durations = durations
        self.t = offset + np.arange(self.n) / self.fps
        self.names = [p[0] for p in self.phases]

    def progress(self, name: str) -> np.ndarray:
        """(n,) linear progress through phase ``name``: 0 before, 1 after."""
        k = self.names.index(name)
        return np.clip((self.t - self.starts[k]) / self.durations[k], 0.0, 1.0)

    def ramp(self, name: str) -> np.ndarray:
        """(n,) smootherstep of :meth:`progress` (C2 from 0 to 1 across the phase)."""
        return smootherstep(self.progress(name))

    def since(self, name: str) -> np.ndarray:
        """(n,) seconds since the start of phase ``name`` (negative before it)."""
        return self.t - self.starts[self.names.index(name)]


# --------------------------------------------------------------------------- geometry
def partner_frame(skeleton: Skeleton, theta: np.ndarray, joint: str = "chest"):
    """Posed frame of ``joint``: rotations (N, 3, 3) (columns: the person's right, forward,
    up) and origins (N, 3) metres. Joint frames are world-aligned in the reference pose."""
    T = skeleton.forward_kinematics(theta)[:, skeleton.index[joint]]
    origin = T[:, :3, :3] @ skeleton.positions[skeleton.index[joint]] + T[:, :3, 3]
    return T[:, :3, :3], origin


def to_frame(R: np.ndarray, o: np.ndarray, points: np.ndarray) -> np.ndarray:
    """World points (N, P, 3) into frames (N, 3, 3), (N, 3): local = R^T (p - o)."""
    return np.einsum("nba,npb->npa", R, points - o[:, None])


def from_frame(R: np.ndarray, o: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Local points (N, P, 3) or (P, 3) in frames (N, 3, 3), (N, 3) -> world (N, P, 3)."""
    local = np.broadcast_to(local, (len(R),) + np.shape(local)[-2:])
    return np.einsum("nab,npb->npa", R, local) + o[:, None]


def arc_blend(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Blend local points a -> b (N, P, 3) by w (N,) along arcs about the local z axis:
    radius, angle (the short way round) and height interpolated separately, so a point
    moving from the front of the partner to the back passes round the side."""
    ra, rb = np.hypot(a[..., 0], a[..., 1]), np.hypot(b[..., 0], b[..., 1])
    pa, pb = np.arctan2(a[..., 1], a[..., 0]), np.arctan2(b[..., 1], b[..., 0])
    dp = (pb - pa + np.pi) % (2 * np.pi) - np.pi
    w = np.asarray(w, dtype=np.float64)[:, None]
    r = (1 - w) * ra + w * rb
    p = pa + w * dp
    z = (1 - w) * a[..., 2] + w * b[..., 2]
    return np.stack([r * np.cos(p), r * np.sin(p), z], -1)


def torso_clearance(
    skeleton: Skeleton, theta: np.ndarray, partner: Skeleton, partner_theta: np.ndarray
) -> np.ndarray:
    """(N,) how far (metres) this person's elbows and the middles of its upper arms and
    forearms stay outside the partner's trunk, modelled as a capsule from the pelvis to the
    shoulder line with the chest's half-depth as radius; negative: an arm inside the trunk.
    Hands are left out: they may press on the partner."""
    J = skeleton.joint_positions(theta)
    pts = []
    for side in ("l", "r"):
        sh = J[:, skeleton.index[f"shoulder_{side}"]]
        el = J[:, skeleton.index[f"elbow_{side}"]]
        wr = J[:, skeleton.index[f"wrist_{side}"]]
        pts += [el, 0.5 * (sh + el), 0.5 * (el + wr)]
    P = np.stack(pts, axis=1)  # (N, Q, 3)
    K = partner.joint_positions(partner_theta)
    a = K[:, partner.index["pelvis"]]
    b = 0.5 * (K[:, partner.index["shoulder_l"]] + K[:, partner.index["shoulder_r"]])
    ab = b - a
    u = np.clip(np.einsum("nqk,nk->nq", P - a[:, None], ab) / np.sum(ab * ab, 1)[:, None], 0, 1)
    closest = a[:, None] + u[..., None] * ab[:, None]
    d = np.linalg.norm(P - closest, axis=-1).min(axis=1)
    return d - CHEST_HALF_DEPTH_FRACTION * stature(partner)


# --------------------------------------------------------------------------- helpers
def _facing_pair(d: np.ndarray, lateral: np.ndarray | None = None):
    """Stance centres and headings of A and B facing each other across distance d (N,)."""
    n = len(d)
    lat = np.zeros(n) if lateral is None else lateral
    a = np.stack([-0.5 * d, lat], 1)
    b = np.stack([0.5 * d, -lat], 1)
    return a, np.full(n, -np.pi / 2), b, np.full(n, np.pi / 2)


def _relaxed_arms(angles: Angles, n: int, amount: np.ndarray | float = 1.0) -> None:
    """Arms hanging, slightly bent (added on top of the A-pose)."""
    for side in ("l", "r"):
        arm(angles, side, n, raise_=-0.55 * np.asarray(amount), elbow=0.25 * np.asarray(amount))


def _mirror_x(p: np.ndarray) -> np.ndarray:
    return np.asarray(p) * np.array([-1.0, 1.0, 1.0])


def _solve_contacts(
    skeletons: Sequence[Skeleton],
    thetas: list[np.ndarray],
    contacts: Callable[[list[np.ndarray]], dict[int, dict[str, tuple]]],
    iterations: int = 1,
) -> list[np.ndarray]:
    """Arm IK for contacts that may depend on the partner's pose.

    contacts(thetas) -> {person: {side: (targets (N, 3, 3), weights (N,)[, point weights
    (3,)])}}; with more than one iteration the targets are re-evaluated on the solved poses,
    so that a grip on a partner's arm follows that arm.
    """
    base = [t.copy() for t in thetas]
    out = [t.copy() for t in thetas]
    for _ in range(iterations):
        spec = contacts(out)
        new = []
        for k, sk in enumerate(skeletons):
            arms = spec.get(k, {})
            if not arms:
                new.append(base[k].copy())
                continue
            targets = {s: v[0] for s, v in arms.items()}
            weights = {s: v[1] for s, v in arms.items()}
            points = {s: v[2] for s, v in arms.items() if len(v) > 2}
            new.append(reach(sk, base[k], targets, weights, points))
        out = new
    return out


def _wrap_targets(
    me: Skeleton,
    me_theta: np.ndarray,
    partner: Skeleton,
    partner_theta: np.ndarray,
    side: str,
    local: np.ndarray,
    w: np.ndarray,
) -> np.ndarray:
    """Targets (N, 3, 3) for ``side``'s elbow, wrist and hand: the scripted arm's points
    carried along arcs round the partner's chest to ``local`` (3, 3) (partner chest frame,
    scaled by the partner's stature / 1.75 m) by weight w (N,)."""
    R, o = partner_frame(partner, partner_theta)
    scripted = to_frame(R, o, arm_points(me, me_theta, side))
    goal = np.broadcast_to(local * stature(partner) / 1.75, scripted.shape)
    return from_frame(R, o, arc_blend(scripted, goal, w))


# --------------------------------------------------------------------------- hug
#: Embrace targets in the partner's chest frame (x right, y forward, z up), metres at a
#: partner stature of 1.75 m, for the hugger's RIGHT arm (round the partner's left side);
#: rows: elbow, wrist, hand tip. The left arm is the mirror image (x negated).
HUG_HIGH = np.array([[-0.22, -0.03, 0.10], [-0.07, -0.17, 0.15], [0.08, -0.17, 0.16]])
HUG_LOW = np.array([[-0.21, 0.00, -0.17], [-0.07, -0.16, -0.21], [0.08, -0.15, -0.22]])


def hug(
    skeletons: Sequence[Skeleton], n: int, fps: float, rng: np.random.Generator
) -> list[np.ndarray]:
    """Approach from ~1.2 m, embrace (arms round the partner's torso), sway, release, part."""
    A, B = skeletons[:2]
    tl = Timeline(
        [
            ("stand", 0.4, False),
            ("approach", 1.6, False),
            ("close", 1.0, False),
            ("hold", 2.0, True),
            ("release", 0.9, False),
            ("back", 1.0, False),
            ("rest", 0.4, True),
        ],
        n,
        fps,
        key="close",
    )
    d0 = rng.uniform(1.1, 1.3)
    d_mid, d_hug, d_rel, d_end = 0.78, HUG_STANCE_DISTANCE_M, 0.68, rng.uniform(0.9, 1.1)
    d = (
        d0
        + (d_mid - d0) * tl.ramp("approach")
        + (d_hug - d_mid) * tl.ramp("close")
        + (d_rel - d_hug) * tl.ramp("release")
        + (d_end - d_rel) * tl.ramp("back")
    )
    embrace = tl.ramp("close") - tl.ramp("release")  # 0..1..0
    torso_gap = rng.uniform(*HUG_TORSO_DISTANCE_M)
    # Each steps a little to its own left so that the heads pass each other.
    ca, ya, cb, yb = _facing_pair(d, HUG_SIDE_STEP_M * embrace)
    sway_t = tl.since("hold")
    sway = 0.05 * np.sin(2 * np.pi * 0.45 * sway_t) * embrace * tl.ramp("hold")
    right_high = bool(rng.integers(2))
    plans = []
    for k, (sk, c, y) in enumerate(((A, ca, ya), (B, cb, yb))):
        H = stature(sk)
        # Lean in from the ankles so the torso centres meet at torso_gap.
        lever = 0.67 * H - 0.039 * H
        forward_gap = np.sqrt(torso_gap**2 - (2 * HUG_SIDE_STEP_M) ** 2)
        lean = np.arcsin(np.clip(0.5 * (d_hug - forward_gap) / lever, 0, 0.3)) * embrace
        angles: Angles = {}
        arms_up = tl.ramp("approach") - tl.ramp("back")
        _relaxed_arms(angles, n, 1.0 - arms_up)
        for side in ("l", "r"):
            arm(angles, side, n, raise_=0.25 * arms_up, flex=0.9 * arms_up, elbow=0.7 * arms_up)
        add(angles, "spine.0", -0.05 * embrace, n)
        add(angles, "neck.2", 0.6 * embrace, n)  # head to the own left, past the partner's
        add(angles, "neck.1", -0.3 * embrace, n)
        add(angles, "spine.1", -0.06 * embrace, n)
        plans.append(
            BodyPlan(
                fps,
                c,
                y,
                lean=lean,
                tilt=sway if k == 0 else -sway,
                squat=0.015 * embrace,
                angles=angles,
                step_period_s=0.85 * stride_period(sk),
                step_offset_s=0.25 * k,
            )
        )
    bodies = [realise(sk, p) for sk, p in zip((A, B), plans, strict=True)]

    def contacts(thetas: list[np.ndarray]):
        spec: dict[int, dict] = {}
        for k, (me, other) in enumerate(((A, B), (B, A))):
            high_side = "r" if right_high else "l"
            spec[k] = {}
            for side in ("l", "r"):
                local = HUG_HIGH if side == high_side else HUG_LOW
                local = local if side == "r" else _mirror_x(local)
                tgt = _wrap_targets(me, thetas[k], other, thetas[1 - k], side, local, embrace)
                spec[k][side] = (tgt, (embrace > 1e-6).astype(float))
        return spec

    return _solve_contacts((A, B), bodies, contacts, iterations=1)


# --------------------------------------------------------------------------- push
def _shoulder_targets(
    pusher: Skeleton, partner: Skeleton, partner_theta: np.ndarray, side: str
) -> np.ndarray:
    """(N, 3, 3) elbow/wrist/hand targets of a two-handed push on the partner's shoulder
    facing the pusher's ``side`` hand (the partner's opposite shoulder)."""
    R, o = partner_frame(partner, partner_theta)
    H = stature(partner)
    # The pusher's right hand meets the partner's left shoulder (partner x < 0).
    sx = -1.0 if side == "r" else 1.0
    shoulder = np.array([sx * 0.105 * H, 0.0, 0.10 * H])  # partner shoulder, chest frame
    local = np.stack(
        [
            shoulder + [sx * 0.04, 0.34, -0.10],  # elbow (weight 0: left to the IK)
            shoulder + [0.0, 0.12, -0.02],  # wrist, in front of the shoulder
            shoulder + [0.0, 0.07, 0.10],  # hand tip, fingers up against it
        ]
    )
    return from_frame(R, o, local)


def push(
    skeletons: Sequence[Skeleton], n: int, fps: float, rng: np.random.Generator
) -> list[np.ndarray]:
    """A steps in and shoves B's shoulders with both hands; B is thrown back, stumbles a few
    quick steps backwards and recovers; A lowers the arms."""
    A, B = skeletons[:2]
    tl = Timeline(
        [
            ("stand", 0.5, True),
            ("reach", 0.6, False),
            ("shove", 0.35, False),
            ("stumble", 0.8, False),
            ("recover", 1.0, False),
            ("rest", 0.6, True),
        ],
        n,
        fps,
        key="shove",
    )
    d0 = rng.uniform(0.8, 0.9)
    back = rng.uniform(0.4, 0.55)
    step_in = 0.18
    # Stance centres along x: A steps in while reaching and follows through on the shove;
    # B is pushed back during the shove and stumbles further.
    xa = -0.5 * d0 + step_in * tl.ramp("reach") + 0.08 * tl.ramp("shove")
    xb = 0.5 * d0 + 0.3 * back * tl.ramp("shove") + 0.7 * back * tl.ramp("stumble")
    ca = np.stack([xa, np.zeros(n)], 1)
    cb = np.stack([xb, np.zeros(n)], 1)
    reach_w = tl.ramp("reach") - tl.ramp("stumble")  # hands on B's shoulders
    angles_a: Angles = {}
    _relaxed_arms(angles_a, n, 1.0 - tl.ramp("reach") + tl.ramp("recover"))
    lift = tl.ramp("reach") - tl.ramp("recover")
    for side in ("l", "r"):
        arm(angles_a, side, n, raise_=-0.2 * lift, flex=1.3 * lift, elbow=0.5 * lift)
    add(angles_a, "spine.0", -0.12 * lift, n)
    lean_a = 0.10 * (tl.ramp("reach") - tl.ramp("recover")) + 0.05 * (
        tl.ramp("shove") - tl.ramp("stumble")
    )
    # B: thrown back at the shove, arms fly up and forward, recovers while stumbling.
    jolt = tl.ramp("shove") - tl.ramp("recover")
    lean_b = -0.14 * (tl.ramp("shove") - tl.ramp("stumble")) - 0.05 * (
        tl.ramp("stumble") - tl.ramp("recover")
    )
    angles_b: Angles = {}
    _relaxed_arms(angles_b, n, 1.0 - jolt)
    for side, ph in (("l", 0.0), ("r", 0.7)):
        flail = jolt * (0.7 + 0.2 * np.sin(2 * np.pi * 1.5 * tl.since("shove") + ph))
        arm(angles_b, side, n, raise_=0.6 * flail, flex=0.8 * flail, elbow=0.6 * flail)
    add(angles_b, "spine.0", 0.15 * (tl.ramp("shove") - tl.ramp("recover")), n)
    add(angles_b, "neck.0", -0.2 * (tl.ramp("shove") - tl.ramp("recover")), n)
    plans = [
        BodyPlan(
            fps, ca, -np.pi / 2, lean=lean_a, angles=angles_a, step_period_s=0.9, step_offset_s=0.4  # type: ignore[arg-type]  # scalar yaw broadcast
        ),
        BodyPlan(
            fps,
            cb,
            np.pi / 2 + 0.25 * tl.ramp("stumble") * rng.choice([-1.0, 1.0]),
            lean=lean_b,
            angles=angles_b,
            step_period_s=0.55,
            step_offset_s=0.1,
        ),
    ]
    bodies = [realise(sk, p) for sk, p in zip((A, B), plans, strict=True)]

    def contacts(thetas: list[np.ndarray]):
        spec: dict[int, dict[str, tuple]] = {0: {}}
        for side in ("l", "r"):
            spec[0][side] = (_shoulder_targets(A, B, thetas[1], side), reach_w, [0.0, 1.0, 1.0])
        return spec

    return _solve_contacts((A, B), bodies, contacts, iterations=1)


# --------------------------------------------------------------------------- wrestle
#: Grips a wrestler's hand takes on the partner, by name -> function of the partner's posed
#: joints; "near" is the partner's side facing the hand (the partner's left for a right hand).
WRESTLE_GRIPS = ("shoulder", "neck", "upper_arm", "cross_arm")
#: Grip schedule: every GRIP_PERIOD_S one hand of a wrestler changes grip over
#: GRIP_CHANGE_S, lifted GRIP_LIFT_M over the partner so as not to pass through.
GRIP_PERIOD_S = 1.4
GRIP_CHANGE_S = 0.45
GRIP_LIFT_M = 0.07


def _grip_points(partner: Skeleton, partner_theta: np.ndarray, grip: str, near: str) -> np.ndarray:
    """(N, 2, 3) wrist and hand-tip targets of a grip on the partner (world, metres)."""
    P = partner.joint_positions(partner_theta)
    R, _ = partner_frame(partner, partner_theta)
    right, fwd, up = R[:, :, 0], R[:, :, 1], R[:, :, 2]
    far = "r" if near == "l" else "l"
    lateral = right if near == "r" else -right  # from the partner's midline to the near side
    s = stature(partner) / 1.75
    if grip == "shoulder":
        sh = P[:, partner.index[f"shoulder_{near}"]]
        wrist = sh + s * (0.07 * up + 0.08 * fwd + 0.02 * lateral)
        hand = sh + s * (0.09 * up - 0.06 * fwd - 0.02 * lateral)
    elif grip == "neck":
        nk = P[:, partner.index["neck"]]
        wrist = nk + s * (0.12 * lateral + 0.02 * up + 0.02 * fwd)
        hand = nk + s * (0.02 * lateral - 0.09 * fwd + 0.03 * up)
    else:
        side = near if grip == "upper_arm" else far
        out = right if side == "r" else -right
        mid = 0.5 * (P[:, partner.index[f"shoulder_{side}"]] + P[:, partner.index[f"elbow_{side}"]])
        wrist = mid + s * (0.07 * out + 0.05 * up)
        hand = mid + s * (0.02 * out - 0.06 * up)
    return np.stack([wrist, hand], axis=1)


def wrestle(
    skeletons: Sequence[Skeleton], n: int, fps: float, rng: np.random.Generator
) -> list[np.ndarray]:
    """Face to face, bent forward, knees bent, heads side by side; hands on each other's
    shoulders, necks and arms. The pair circles and shoves back and forth, and every
    :data:`GRIP_PERIOD_S` a hand changes grip, often crossing over to the partner's far arm."""
    A, B = skeletons[:2]
    t = np.arange(n) / fps
    ph, engage, (ca, ya, cb, yb) = _wrestle_paths(t, n, rng)
    plans = [
        _wrestle_plan(sk, k, c, y, t, n, fps, ph, engage)
        for k, (sk, c, y) in enumerate(((A, ca, ya), (B, cb, yb)))
    ]
    bodies = [realise(sk, p) for sk, p in zip((A, B), plans, strict=True)]
    schedules = _grip_schedules(rng)
    contacts = _wrestle_contacts(A, B, schedules, t, n, engage)
    return _solve_contacts((A, B), bodies, contacts, iterations=1)


def _wrestle_paths(t: np.ndarray, n: int, rng: np.random.Generator):
    """Random phases (4,), the engagement (N,) in [0, 1] (from a stand unless the clip is
    short), and the pair's stance centres (N, 2) metres and headings (N,) radians: facing at
    a varying distance, shoving along the pair axis, which turns about the origin."""
    ph = rng.uniform(0, 2 * np.pi, size=4)
    turn = rng.choice([-1.0, 1.0]) * rng.uniform(0.25, 0.45)  # rad/s of the pair axis
    d = 0.98 + 0.06 * np.sin(2 * np.pi * 0.35 * t + ph[0])
    surge = 0.12 * np.sin(2 * np.pi * 0.22 * t + ph[1])  # the pair shoves back and forth
    # Engage from a stand, so frame 0 is an upright pose, unless the clip is too short to
    # show both: then it starts engaged.
    clip = t[-1] if n else 0.0
    engage = smootherstep(t / WRESTLE_ENGAGE_S) if clip >= 2 * WRESTLE_ENGAGE_S else np.ones(n)
    ca, ya, cb, yb = _facing_pair(d, 0.11 * engage)
    ca[:, 0] += surge
    cb[:, 0] += surge
    alpha = turn * t  # the pair axis turns about the origin
    Rz = np.stack([np.cos(alpha), -np.sin(alpha), np.sin(alpha), np.cos(alpha)], 1).reshape(
        -1, 2, 2
    )
    ca, cb = np.einsum("nab,nb->na", Rz, ca), np.einsum("nab,nb->na", Rz, cb)
    ya, yb = ya + alpha, yb + alpha
    return ph, engage, (ca, ya, cb, yb)


def _wrestle_plan(
    sk: Skeleton,
    k: int,
    c: np.ndarray,
    y: np.ndarray,
    t: np.ndarray,
    n: int,
    fps: float,
    ph: np.ndarray,
    engage: np.ndarray,
) -> BodyPlan:
    """Wrestler k's plan on the centres c (N, 2) metres and headings y (N,) radians: bent
    forward, knees bent, looking up at the partner, arms raised to grip."""
    angles: Angles = {}
    add(angles, "spine.0", -0.32 * engage, n)
    add(angles, "spine.2", 0.12 * np.sin(2 * np.pi * 0.5 * t + ph[2] + k) * engage, n)
    add(angles, "neck.0", 0.3 * engage, n)  # look up at the partner
    add(angles, "neck.1", -0.2 * engage, n)  # head to the own left
    for side in ("l", "r"):
        arm(angles, side, n, raise_=0.1, flex=1.1 * engage, elbow=0.9 * engage)
    return BodyPlan(
        fps,
        c,
        y,
        lean=0.12 * engage,
        squat=0.06 * engage,
        tilt=0.05 * np.sin(2 * np.pi * 0.3 * t + ph[3] + np.pi * k) * engage,
        angles=angles,
        stance_width=0.2 * stature(sk),
        step_period_s=0.8,
        step_offset_s=0.4 * k,
    )


def _grip_schedules(rng: np.random.Generator) -> dict:
    """Grip schedules: slot j of hand (k, side) starts at (j + offset) * period. Returns
    {(person, side): (grip indices into WRESTLE_GRIPS, offset in periods)}."""
    schedules = {}
    for k in (0, 1):
        for side, choices in (("r", (0, 1, 3, 0, 2, 3)), ("l", (2, 0, 2, 3, 0, 2))):
            start = int(rng.integers(len(choices)))
            schedules[(k, side)] = (np.roll(choices, -start), 0.5 * (side == "l") + 0.25 * k)
    return schedules


def _wrestle_contacts(
    A: Skeleton, B: Skeleton, schedules: dict, t: np.ndarray, n: int, engage: np.ndarray
):
    """The hand targets of ``_solve_contacts``: every hand on its scheduled grip on the
    partner at the partner's current pose, moving to the next grip over GRIP_CHANGE_S with
    a lift of GRIP_LIFT_M (metres) along the own up axis."""

    def contacts(thetas: list[np.ndarray]):
        spec: dict[int, dict] = {}
        for k, (me, other) in enumerate(((A, B), (B, A))):
            spec[k] = {}
            me_up = partner_frame(me, thetas[k])[0][:, :, 2]
            for side in ("l", "r"):
                near = "l" if side == "r" else "r"
                grips = [_grip_points(other, thetas[1 - k], g, near) for g in WRESTLE_GRIPS]
                order, offset = schedules[(k, side)]
                slot = np.floor(t / GRIP_PERIOD_S - offset).astype(int)
                u = smootherstep((t - (slot + offset) * GRIP_PERIOD_S) / GRIP_CHANGE_S)
                now = order[slot % len(order)]
                before = order[(slot - 1) % len(order)]
                idx = np.arange(n)
                g_now = np.stack(grips)[now, idx]  # (N, 2, 3)
                g_before = np.stack(grips)[before, idx]
                changing = (now != before)[:, None, None]
                lift = GRIP_LIFT_M * np.sin(np.pi * u)[:, None, None] * me_up[:, None, :]
                wh = (1 - u[:, None, None]) * g_before + u[:, None, None] * g_now
                wh = np.where(changing, wh + lift, g_now)
                targets = np.concatenate([wh[:, :1], wh], axis=1)  # elbow slot unused
                spec[k][side] = (targets, engage, [0.0, 1.0, 1.0])
        return spec

    return contacts


# --------------------------------------------------------------------------- arms crossing
def arms_crossing(
    skeletons: Sequence[Skeleton], n: int, fps: float, rng: np.random.Generator
) -> list[np.ndarray]:
    """Side by side ~0.6 m apart, turned a little towards each other; each reaches with the
    near arm across in front of the other (pointing past them), the arms crossing between
    them, one above the other; they take turns being above. Silhouettes overlap in most views."""
    A, B = skeletons[:2]
    t = np.arange(n) / fps
    gap = rng.uniform(0.55, 0.65)
    turn_in = rng.uniform(0.2, 0.45)
    period = CROSS_PERIOD_S
    # A clip shorter than one cycle starts with the arms already out.
    tc = t + (0.3 * period if n and t[-1] < period else 0.0)
    k_cycle = np.floor(tc / period).astype(int)
    u = (tc % period) / period
    # Reach out over the first 30 % of a cycle, hold (with a little wave) to 65 %, come back.
    w = smootherstep(u / 0.3) * (1 - smootherstep((u - 0.65) / 0.3))
    a_above = (k_cycle + int(rng.integers(2))) % 2 == 0
    sway = 0.03 * np.sin(2 * np.pi * 0.3 * t)
    ca = np.stack([-0.5 * gap + sway, 0.05 * np.sin(2 * np.pi * 0.2 * t)], 1)
    cb = np.stack([0.5 * gap + sway, -0.05 * np.sin(2 * np.pi * 0.2 * t)], 1)
    ya = -turn_in + 0.1 * np.sin(2 * np.pi * 0.25 * t)
    yb = turn_in + 0.1 * np.sin(2 * np.pi * 0.25 * t + 1.0)
    plans = []
    for c, y in ((ca, ya), (cb, yb)):
        angles: Angles = {}
        _relaxed_arms(angles, n)
        plans.append(BodyPlan(fps, c, y, angles=angles, step_period_s=1.0))
    bodies = [realise(sk, p) for sk, p in zip((A, B), plans, strict=True)]

    def contacts(thetas: list[np.ndarray]):
        spec: dict[int, dict] = {}
        # A (left person) reaches with its right arm, B with its left one.
        for k, (other, side) in enumerate(((B, "r"), (A, "l"))):
            R, o = partner_frame(other, thetas[1 - k])
            H = stature(other)
            above = a_above if k == 0 else ~a_above
            dz = np.where(above, 0.07, -0.07)[:, None] * H / 1.75
            sx = 1.0 if side == "r" else -1.0  # towards the far side of the partner
            wave = 0.04 * np.sin(2 * np.pi * 1.2 * t)[:, None]
            hand = np.array([sx * 0.30, 0.42, 0.05]) * H / 1.75
            wrist = np.array([sx * 0.12, 0.40, 0.03]) * H / 1.75
            # The elbow row is unused (weight 0: the solver places the elbow).
            local = np.broadcast_to(np.stack([wrist, wrist, hand]), (n, 3, 3)).copy()
            local[:, 1:, 2] += dz
            local[:, 2, 0] += wave[:, 0]
            tgt = from_frame(R, o, local)
            spec[k] = {side: (tgt, w, [0.0, 1.0, 1.0])}
        return spec

    return _solve_contacts((A, B), bodies, contacts, iterations=1)
