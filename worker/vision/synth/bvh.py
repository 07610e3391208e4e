"""BVH motion files (Biovision hierarchy): read, write, and forward kinematics.

Conventions of the format, written once here:

* ``HIERARCHY`` declares a tree of joints; each has an ``OFFSET`` (its origin in the parent's
  frame, file units) and ``CHANNELS`` (a subset of ``Xposition Yposition Zposition Xrotation
  Yrotation Zrotation`` in any order); a joint may end in one ``End Site`` (an offset only).
* ``MOTION`` gives ``Frames: F``, ``Frame Time: dt`` (seconds) and F lines of all channel values,
  joint by joint in declaration order: positions in file units, rotations in degrees.
* A joint's local transform is ``Trans(offset + position channels) @ R``, where the rotation is
  the product of the elementary rotations in the order the channels are listed:
  ``Zrotation Xrotation Yrotation`` means ``R = Rz @ Rx @ Ry`` (intrinsic Z, then X, then Y).
  The global transform is the product of the local transforms from the root down.

The file's up axis and units are not stated by the format; see :mod:`worker.vision.synth.retarget`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

#: Channel names of the format, with the axis index they act on.
POSITION_CHANNELS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}
ROTATION_CHANNELS = {"Xrotation": "X", "Yrotation": "Y", "Zrotation": "Z"}
#: Decimal places written for offsets and channel values (file units, degrees): a round trip
#: changes a value by at most half a unit of the last place, 5e-7.
DEFAULT_DECIMALS = 6


class BvhError(ValueError):
    """A BVH file or motion is malformed (the message says where)."""


@dataclass
class BvhSkeleton:
    """The HIERARCHY of a BVH file.

    names: (J,) joint names, parents before children (declaration order), End Sites excluded.
    parents: (J,) int64 parent index, -1 for the root (joint 0).
    offsets: (J, 3) float64, file units, each joint's origin in its parent's frame.
    channels: per joint, the tuple of its channel names in file order.
    end_sites: joint index -> (3,) float64 offset (file units) of its End Site, if it has one.
    """

    names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: list[tuple[str, ...]]
    end_sites: dict[int, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.parents = np.asarray(self.parents, dtype=np.int64)
        self.offsets = np.asarray(self.offsets, dtype=np.float64)
        J = len(self.names)
        if self.parents.shape != (J,) or self.offsets.shape != (J, 3) or len(self.channels) != J:
            raise BvhError(
                f"skeleton arrays disagree: {J} names, parents {self.parents.shape}, "
                f"offsets {self.offsets.shape} (expected ({J}, 3)), {len(self.channels)} channel lists"
            )
        for i, p in enumerate(self.parents):
            if (i == 0) != (p == -1) or p >= i:
                raise BvhError(f"joint {self.names[i]!r}: bad parent index {p}")
        for i, chans in enumerate(self.channels):
            for c in chans:
                if c not in POSITION_CHANNELS and c not in ROTATION_CHANNELS:
                    raise BvhError(f"joint {self.names[i]!r}: unknown channel {c!r}")
        self.end_sites = {
            int(k): np.asarray(v, dtype=np.float64) for k, v in self.end_sites.items()
        }

    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def n_channels(self) -> int:
        return sum(len(c) for c in self.channels)

    @property
    def channel_starts(self) -> np.ndarray:
        """(J + 1,) int64: joint j's channels are columns ``starts[j]:starts[j + 1]``."""
        return np.concatenate([[0], np.cumsum([len(c) for c in self.channels])]).astype(np.int64)

    def index(self, name: str) -> int:
        """Index of the joint called ``name`` (KeyError naming it if absent)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"BVH joint {name!r} not in skeleton") from None

    @property
    def children(self) -> list[list[int]]:
        out: list[list[int]] = [[] for _ in self.names]
        for i, p in enumerate(self.parents[1:], start=1):
            out[p].append(i)
        return out


@dataclass
class BvhMotion:
    """A BVH skeleton with its channel values per frame.

    frame_time_s: seconds between frames.
    values: (F, C) float64 channel values in file order; positions in file units, rotations in
        degrees.
    """

    skeleton: BvhSkeleton
    frame_time_s: float
    values: np.ndarray

    def __post_init__(self) -> None:
        self.values = np.asarray(self.values, dtype=np.float64)
        C = self.skeleton.n_channels
        if self.values.ndim != 2 or self.values.shape[1] != C:
            raise BvhError(f"values: expected shape (F, {C}), got {self.values.shape}")
        if not self.frame_time_s > 0:
            raise BvhError(f"frame time must be positive, got {self.frame_time_s}")

    @property
    def n_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time_s

    @property
    def duration_s(self) -> float:
        """Time of the last frame, seconds (the first is at 0)."""
        return (self.n_frames - 1) * self.frame_time_s

    def local_transforms(self) -> np.ndarray:
        """(F, J, 4, 4) float64 local transforms ``Trans(offset + positions) @ R`` per joint."""
        sk = self.skeleton
        F, J = self.n_frames, sk.n_joints
        out = np.zeros((F, J, 4, 4))
        out[:, :, 3, 3] = 1.0
        out[:, :, :3, 3] = sk.offsets[None]
        starts = sk.channel_starts
        out[:, :, :3, :3] = np.eye(3)
        # Joints sharing one rotation order are converted together (scipy: upper case = intrinsic,
        # R = R1 @ R2 @ R3 for the sequence "123", which is the BVH convention).
        by_order: dict[str, list[tuple[int, list[int]]]] = {}
        for j, chans in enumerate(sk.channels):
            cols = [int(starts[j]) + k for k, c in enumerate(chans) if c in ROTATION_CHANNELS]
            for k, c in enumerate(chans):
                if c in POSITION_CHANNELS:
                    out[:, j, POSITION_CHANNELS[c], 3] += self.values[:, starts[j] + k]
            if cols:
                order = "".join(ROTATION_CHANNELS[c] for c in chans if c in ROTATION_CHANNELS)
                by_order.setdefault(order, []).append((j, cols))
        for order, items in by_order.items():
            joints = [j for j, _ in items]
            col_index = np.array([c for _, c in items])  # (n, k)
            angles = self.values[:, col_index]  # (F, n, k)
            R = Rotation.from_euler(order, angles.reshape(-1, len(order)), degrees=True)
            out[:, joints, :3, :3] = R.as_matrix().reshape(F, len(joints), 3, 3)
        return out

    def global_transforms(self) -> np.ndarray:
        """(F, J, 4, 4) float64: joint frames in the file's world frame (file units)."""
        local = self.local_transforms()
        out = np.empty_like(local)
        for j, p in enumerate(self.skeleton.parents):
            out[:, j] = local[:, j] if p < 0 else out[:, p] @ local[:, j]
        return out

    def global_positions(self) -> np.ndarray:
        """(F, J, 3) float64 joint origins in the file's world frame, file units."""
        return self.global_transforms()[:, :, :3, 3]

    def global_rotations(self) -> np.ndarray:
        """(F, J, 3, 3) float64 world rotations of the joint frames."""
        return self.global_transforms()[:, :, :3, :3]

    def end_site_positions(self) -> tuple[list[int], np.ndarray]:
        """Joints with an End Site and the sites' world positions: (E,) indices, (F, E, 3)."""
        joints = sorted(self.skeleton.end_sites)
        G = self.global_transforms()
        if not joints:
            return [], np.zeros((self.n_frames, 0, 3))
        offs = np.array([self.skeleton.end_sites[j] for j in joints])  # (E, 3)
        Gj = G[:, joints]  # (F, E, 4, 4)
        pos = np.einsum("feab,eb->fea", Gj[..., :3, :3], offs) + Gj[..., :3, 3]
        return joints, pos


# --------------------------------------------------------------------------- reading
def _parse_hierarchy(tokens: list[str], path: str) -> tuple[BvhSkeleton, int]:
    """Parse tokens from 'HIERARCHY' up to 'MOTION'; returns the skeleton and the next index."""
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    end_sites: dict[int, np.ndarray] = {}
    stack: list[int] = []  # joint index per open brace; -2 marks an End Site block
    i = 1  # tokens[0] == "HIERARCHY"
    pending: int | None = None

    def need(count: int) -> list[str]:
        if i + count > len(tokens):
            raise BvhError(f"{path}: file ends inside the HIERARCHY")
        return tokens[i : i + count]

    while i < len(tokens):
        tok = tokens[i]
        if tok in ("ROOT", "JOINT"):
            (name,) = need(2)[1:]
            if (tok == "ROOT") != (not names):
                raise BvhError(f"{path}: {tok} {name!r} out of place (one ROOT, first)")
            parents.append(stack[-1] if stack else -1)
            if stack and stack[-1] < 0:
                raise BvhError(f"{path}: joint {name!r} inside an End Site")
            names.append(name)
            offsets.append([0.0, 0.0, 0.0])
            channels.append(())
            pending = len(names) - 1
            i += 2
        elif tok == "End":
            if need(2)[1] != "Site" or not stack:
                raise BvhError(f"{path}: bad End Site near joint {names[-1] if names else '?'}")
            pending = -2
            i += 2
        elif tok == "{":
            if pending is None:
                raise BvhError(f"{path}: '{{' without a joint")
            stack.append(pending)
            pending = None
            i += 1
        elif tok == "}":
            if not stack:
                raise BvhError(f"{path}: unbalanced '}}'")
            stack.pop()
            i += 1
        elif tok == "OFFSET":
            vals = need(4)[1:]
            try:
                off = [float(v) for v in vals]
            except ValueError:
                raise BvhError(f"{path}: bad OFFSET {vals}") from None
            if not stack:
                raise BvhError(f"{path}: OFFSET outside a joint")
            if stack[-1] == -2:
                end_sites[stack[-2]] = np.array(off)
            else:
                offsets[stack[-1]] = off
            i += 4
        elif tok == "CHANNELS":
            n = int(need(2)[1])
            chans = tuple(need(2 + n)[2:])
            if not stack or stack[-1] < 0:
                raise BvhError(f"{path}: CHANNELS outside a joint")
            channels[stack[-1]] = chans
            i += 2 + n
        elif tok == "MOTION":
            if stack:
                raise BvhError(f"{path}: HIERARCHY not closed before MOTION")
            break
        else:
            raise BvhError(f"{path}: unexpected token {tok!r} in HIERARCHY")
    else:
        raise BvhError(f"{path}: no MOTION section")
    if not names:
        raise BvhError(f"{path}: no ROOT joint")
    skeleton = BvhSkeleton(names, np.array(parents), np.array(offsets), channels, end_sites)
    return skeleton, i


def read_bvh(path: str | Path) -> BvhMotion:
    """Read a BVH file. Returns the skeleton and all frames' channel values (see module doc)."""
    path = Path(path)
    text = path.read_text(encoding="utf-8", errors="replace")
    head, sep, body = text.partition("MOTION")
    if not sep:
        raise BvhError(f"{path}: no MOTION section")
    tokens = head.split() + ["MOTION"]
    if not tokens or tokens[0] != "HIERARCHY":
        raise BvhError(f"{path}: does not start with HIERARCHY")
    skeleton, _ = _parse_hierarchy(tokens, str(path))
    lines = body.strip().splitlines()
    frames = frame_time = None
    k = 0
    while k < len(lines) and (frames is None or frame_time is None):
        line = lines[k].strip()
        if line.startswith("Frames:"):
            frames = int(line.split(":", 1)[1])
        elif line.startswith("Frame Time:"):
            frame_time = float(line.split(":", 1)[1])
        elif line:
            raise BvhError(f"{path}: expected 'Frames:' and 'Frame Time:', got {line[:40]!r}")
        k += 1
    if frames is None or frame_time is None:
        raise BvhError(f"{path}: 'Frames:' or 'Frame Time:' missing")
    data = " ".join(lines[k:]).split()
    C = skeleton.n_channels
    if len(data) != frames * C:
        raise BvhError(
            f"{path}: {frames} frames x {C} channels = {frames * C} values expected, "
            f"found {len(data)}"
        )
    values = np.array(data, dtype=np.float64).reshape(frames, C)
    return BvhMotion(skeleton, frame_time, values)


# --------------------------------------------------------------------------- writing
def _format_row(values: np.ndarray, decimals: int) -> str:
    return " ".join(f"{v:.{decimals}f}" for v in values)


def write_bvh(motion: BvhMotion, path: str | Path, *, decimals: int = DEFAULT_DECIMALS) -> None:
    """Write ``motion`` as a BVH file (tab-indented, values with ``decimals`` decimal places)."""
    sk = motion.skeleton
    children = sk.children
    out: list[str] = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        pad = "\t" * depth
        out.append(f"{pad}{'ROOT' if j == 0 else 'JOINT'} {sk.names[j]}")
        out.append(pad + "{")
        out.append(f"{pad}\tOFFSET {_format_row(sk.offsets[j], decimals)}")
        out.append(f"{pad}\tCHANNELS {len(sk.channels[j])} {' '.join(sk.channels[j])}".rstrip())
        for c in children[j]:
            emit(c, depth + 1)
        if j in sk.end_sites:
            out.append(f"{pad}\tEnd Site")
            out.append(pad + "\t{")
            out.append(f"{pad}\t\tOFFSET {_format_row(sk.end_sites[j], decimals)}")
            out.append(pad + "\t}")
        out.append(pad + "}")

    emit(0, 0)
    # Children were emitted depth first; the file's joint order must equal ours for the channel
    # columns to line up, which holds when parents precede children in DFS order.
    dfs: list[int] = []
    todo = [0]
    while todo:
        j = todo.pop()
        dfs.append(j)
        todo.extend(reversed(children[j]))
    if dfs != list(range(sk.n_joints)):
        raise BvhError("joints must be in depth-first declaration order to be written")
    out.append("MOTION")
    out.append(f"Frames: {motion.n_frames}")
    out.append(f"Frame Time: {motion.frame_time_s:.9g}")
    out.extend(_format_row(row, decimals) for row in motion.values)
    Path(path).write_text("\n".join(out) + "\n", encoding="utf-8")
