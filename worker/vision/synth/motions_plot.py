"""Stick-figure pictures of motions, for people to check them (PIL, orthographic views).

Views: "front" looks along +y (x to the right, z up), "side" along -x (y to the right, z up),
"top" down the z axis (x to the right, y up). One column per frame, one row per view; each
person has a colour, its left limbs drawn lighter.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from worker.vision.body.skeleton import Skeleton

#: Half-width of the world window drawn per view, metres, centred at the origin.
DEFAULT_HALF_WIDTH_M = 1.6
#: Vertical views span heights from FLOOR_MARGIN_M to FIGURE_TOP_M, metres.
FLOOR_MARGIN_M = -0.1
FIGURE_TOP_M = 2.0
#: Panel width, pixels.
DEFAULT_PANEL_PX = 240
PERSON_COLOURS = ((220, 40, 40), (40, 90, 220), (30, 160, 60), (200, 140, 20))
_VIEW_AXES = {"front": (0, 2), "side": (1, 2), "top": (0, 1)}


def _segments(skeleton: Skeleton, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Posed bones (S, 2, 3): each joint to its parent, and the tips (head, hands, toes); and
    (S,) bool, whether the bone is on the person's left (drawn lighter)."""
    P = skeleton.joint_positions(theta)
    T = skeleton.forward_kinematics(theta)
    segs, left = [], []
    for j, p in enumerate(skeleton.parents):
        if p >= 0:
            segs.append((P[p], P[j]))
            left.append(skeleton.names[j].endswith("_l"))
    for j, joint in enumerate(skeleton.joints):
        if joint.tip is not None:
            segs.append((P[j], T[j, :3, :3] @ joint.tip + T[j, :3, 3]))
            left.append(skeleton.names[j].endswith("_l"))
    return np.array(segs), np.array(left)


def stick_figure_strip(
    skeletons: Sequence[Skeleton],
    thetas: Sequence[np.ndarray],
    frames: Sequence[int],
    path: str | Path,
    *,
    views: Sequence[str] = ("front", "side", "top"),
    half_width_m: float = DEFAULT_HALF_WIDTH_M,
    panel_px: int = DEFAULT_PANEL_PX,
    title: str = "",
) -> Path:
    """Draw persons (thetas[k]: (N, D) poses of skeletons[k]) at ``frames`` into a PNG."""
    frames = list(frames)
    cols = len(frames)
    header = 16 if title else 0
    px_per_m = panel_px / (2 * half_width_m)
    # Vertical views span the floor to FIGURE_TOP_M; the top view is square.
    heights = [
        int(round((FIGURE_TOP_M - FLOOR_MARGIN_M) * px_per_m)) if v != "top" else panel_px
        for v in views
    ]
    img = Image.new("RGB", (cols * panel_px, sum(heights) + header), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    if title:
        draw.text((4, 2), title, fill=(0, 0, 0))
    y0 = header
    for view, height in zip(views, heights, strict=True):
        a, b = _VIEW_AXES[view]
        vertical = view != "top"
        lo = FLOOR_MARGIN_M if vertical else -half_width_m
        for c, f in enumerate(frames):
            x0 = c * panel_px

            def to_px(p, x0=x0, y0=y0, a=a, b=b, lo=lo, height=height):
                u = x0 + (p[a] + half_width_m) * px_per_m
                v = y0 + height - (p[b] - lo) * px_per_m
                return (float(u), float(v))

            draw.rectangle([x0, y0, x0 + panel_px - 1, y0 + height - 1], outline=(200, 200, 200))
            if vertical:
                draw.line(
                    [to_px(np.full(3, -9.0) * [1, 1, 0]), to_px(np.full(3, 9.0) * [1, 1, 0])],
                    fill=(150, 150, 150),
                )
            else:
                draw.line(
                    [to_px(np.array([-0.1, 0.0, 0])), to_px(np.array([0.1, 0.0, 0]))],
                    fill=(150, 150, 150),
                )
                draw.line(
                    [to_px(np.array([0.0, -0.1, 0])), to_px(np.array([0.0, 0.1, 0]))],
                    fill=(150, 150, 150),
                )
            for k, (sk, th) in enumerate(zip(skeletons, thetas, strict=True)):
                colour = PERSON_COLOURS[k % len(PERSON_COLOURS)]
                light = tuple(int(255 - 0.45 * (255 - v)) for v in colour)
                theta = np.asarray(th)[min(f, len(th) - 1)]
                segs, left = _segments(sk, theta)
                for (s0, s1), is_left in zip(segs, left, strict=True):
                    draw.line([to_px(s0), to_px(s1)], fill=light if is_left else colour, width=2)
            draw.text((x0 + 3, y0 + 2), f"{view} f{f}", fill=(0, 0, 0))
        y0 += height
    path = Path(path)
    img.save(path)
    return path
