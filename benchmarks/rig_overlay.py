"""Overlay: the tracked skeleton over a frame, the ground truth over the same frame beside it.

Run: .venv/bin/python benchmarks/rig_overlay.py BUNDLE TRACKS_DIR OUT.png --frames 3 20
     [--camera cam00] [--scale 1.0]

One row per frame: left the camera's image with the tracked joints of every person
(tracks.json) drawn as bones, right the same image with the true joints
(ground_truth/joints.json); bones from the persons' templates (templates/<p>.glb), in the
person's colour, projected with the bundle's calibration (lens distortion included). The mean
joint error of each person at that frame (fingers and eyes left out) is written on the left.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from worker.vision.body.gltf_template import load_template  # noqa: E402
from worker.vision.body.rig_joints import is_scored  # noqa: E402
from worker.vision.calibration import read_calibration_json  # noqa: E402

#: BGR colours of persons p1, p2, ...
COLOURS = ((0, 0, 255), (255, 160, 0), (0, 200, 0), (200, 0, 200))


def _draw(image: np.ndarray, camera, parents: np.ndarray, joints: np.ndarray, colour) -> None:
    px = camera.project(joints)
    for j, p in enumerate(parents):
        if p >= 0:
            a, b = (int(round(v)) for v in px[j]), (int(round(v)) for v in px[p])
            cv2.line(image, tuple(a), tuple(b), colour, 2, cv2.LINE_AA)
    for x, y in px:
        cv2.circle(image, (int(round(x)), int(round(y))), 2, colour, -1, cv2.LINE_AA)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("bundle", type=Path)
    ap.add_argument("tracks", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--frames", type=int, nargs="+", required=True)
    ap.add_argument("--camera", default="cam00")
    args = ap.parse_args()

    calib = read_calibration_json(args.bundle / "calibration.json")
    cam = next(c for c in calib.cameras if c.name == args.camera)
    doc = json.loads((args.tracks / "tracks.json").read_text())
    gt = json.loads((args.bundle / "ground_truth" / "joints.json").read_text())
    rows = []
    for f in args.frames:
        image = cv2.imread(str(args.bundle / "cameras" / cam.name / f"{f:06d}.png"))
        left, right = image.copy(), image.copy()
        frame = next(x for x in doc["frames"] if x["index"] == f)
        notes = []
        for k, pid in enumerate(sorted(doc["persons"])):
            t = load_template(args.bundle / "templates" / f"{pid}.glb", name=pid)
            names = t.skeleton.names
            est = np.array([frame["persons"][pid]["joints"][n] for n in names])
            g = gt["persons"][pid]
            true = np.asarray(g["positions"][f])[[g["joint_names"].index(n) for n in names]]
            _draw(left, cam, t.skeleton.parents, est, COLOURS[k % len(COLOURS)])
            _draw(right, cam, t.skeleton.parents, true, COLOURS[k % len(COLOURS)])
            scored = [i for i, n in enumerate(names) if is_scored(n)]
            err = np.linalg.norm(est[scored] - true[scored], axis=1).mean() * 1000.0
            notes.append(f"{pid} {err:.0f} mm")
        cv2.putText(left, f"frame {f} tracked: " + ", ".join(notes), (8, 20),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)  # fmt: skip
        cv2.putText(right, "ground truth", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (255, 255, 255), 1, cv2.LINE_AA)  # fmt: skip
        rows.append(np.hstack([left, right]))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), np.vstack(rows))


if __name__ == "__main__":
    main()
