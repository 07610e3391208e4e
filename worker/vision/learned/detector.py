"""BlazePose's person detector (``pose_detection.tflite``): letterbox, anchors, decoding, NMS.

The conventions are those of MediaPipe's published detector graph
(``mediapipe/modules/pose_detection/pose_detection_cpu.pbtxt``) and model card:

* **Input**: the image letterboxed into 224x224 (aspect ratio kept, the border black), RGB
  mapped to [-1, 1].
* **Anchors** (``SsdAnchorsCalculator``): 5 layers, strides (8, 16, 32, 32, 32), min scale
  0.1484375, max scale 0.75, offset 0.5, aspect ratio 1 plus the interpolated one, fixed anchor
  size. Layers of one stride share a feature map; each layer gives 2 anchors per cell (aspect
  ratio 1 and the interpolated scale), so 28^2 x 2 + 14^2 x 2 + 7^2 x 6 = 2254 anchors, each
  at the cell centre ``((col + 0.5) / n, (row + 0.5) / n)`` with width = height = 1.
* **Decoding** (``TensorsToDetectionsCalculator``, 12 coordinates, x before y, all scales
  224): for anchor ``(ax, ay)`` and regressors ``r``::

      box centre = (r0 / 224 + ax, r1 / 224 + ay),   box size = (r2 / 224, r3 / 224)
      keypoint k = (r[4 + 2k] / 224 + ax, r[5 + 2k] / 224 + ay),   k = 0..3
      score      = sigmoid(clip(logit, -100, 100)),  kept when >= 0.5

  in the normalised 224^2 input (0 at the left/top edge, 1 at the right/bottom edge).
* **Keypoints** (model card): 0 the hip centre, 1 a point on the circle circumscribing the
  whole body, towards the shoulders (its distance from 0 is the circle's radius and the
  direction the body's incline), 2 the shoulder centre, 3 the same for the upper body. The
  box is the face's.
* **NMS** (``NonMaxSuppressionCalculator``): weighted, IoU 0.3: a detection absorbs the
  lower-scored ones that overlap it, and its box and keypoints become their score-weighted
  mean.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from itertools import takewhile

import cv2
import numpy as np
from scipy.special import expit

from worker.vision.learned.imaging import compose, integer_shrink, resize_map
from worker.vision.learned.roi import DEFAULT_SCALE, Roi
from worker.vision.learned.runtime import TfliteModel

INPUT_SIZE = 224
NUM_KEYPOINTS = 4
HIP_CENTRE, BODY_CIRCLE, SHOULDER_CENTRE, UPPER_BODY_CIRCLE = range(NUM_KEYPOINTS)

#: MediaPipe's SSD anchor options for the pose detector.
ANCHOR_STRIDES = (8, 16, 32, 32, 32)
ANCHOR_OFFSET = 0.5
ANCHORS_PER_LAYER = 2  # aspect ratio 1.0 and the interpolated scale
SCORE_CLIP = 100.0


@dataclass(frozen=True, eq=False)
class Detection:
    """One detected person in full-image px.

    ``box``: the face box ``(x0, y0, x1, y1)``; ``keypoints``: shape (4, 2), the hip centre,
    body-circle point, shoulder centre and upper-body-circle point; ``score`` in [0, 1].
    """

    score: float
    box: tuple[float, float, float, float]
    keypoints: np.ndarray

    @property
    def hip_centre(self) -> np.ndarray:
        """The hip centre, px, shape (2,)."""
        return self.keypoints[HIP_CENTRE]

    @property
    def body_radius(self) -> float:
        """Radius of the circle around the hip centre that holds the whole body, px."""
        return float(np.linalg.norm(self.keypoints[BODY_CIRCLE] - self.keypoints[HIP_CENTRE]))

    @property
    def body_box(self) -> tuple[float, float, float, float]:
        """The axis-aligned box of the body circle ``(x0, y0, x1, y1)`` px."""
        (x, y), r = self.hip_centre, self.body_radius
        return (float(x - r), float(y - r), float(x + r), float(y + r))

    def roi(self, scale: float = DEFAULT_SCALE) -> Roi:
        """The landmark model's ROI from the alignment keypoints (0 -> 1)."""
        return Roi.from_alignment(
            self.keypoints[HIP_CENTRE], self.keypoints[BODY_CIRCLE], scale=scale
        )


@cache
def ssd_anchor_centres() -> np.ndarray:
    """The 2254 anchor centres, normalised to the 224^2 input, shape (2254, 2) as (x, y).

    Order as the model's outputs: layers of one stride together, then rows, columns and the
    anchors of a cell.
    """
    centres = []
    layer = 0
    while layer < len(ANCHOR_STRIDES):
        stride = ANCHOR_STRIDES[layer]
        # consecutive layers of one stride share a feature map
        same = sum(1 for _ in takewhile(stride.__eq__, ANCHOR_STRIDES[layer:]))
        n = math.ceil(INPUT_SIZE / stride)
        cell = (np.arange(n) + ANCHOR_OFFSET) / n
        ys, xs = np.meshgrid(cell, cell, indexing="ij")
        grid = np.stack([xs.ravel(), ys.ravel()], axis=1)
        centres.append(np.repeat(grid, ANCHORS_PER_LAYER * same, axis=0))
        layer += same
    return np.concatenate(centres)


def sigmoid(x: np.ndarray) -> np.ndarray:
    """The logistic function ``1 / (1 + exp(-x))``, elementwise (no overflow warnings)."""
    return expit(x)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of boxes ``a`` (n, 4) with ``b`` (m, 4), ``(x0, y0, x1, y1)``; shape (n, m)."""
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=2)
    area_a = np.prod(a[:, 2:] - a[:, :2], axis=1)
    area_b = np.prod(b[:, 2:] - b[:, :2], axis=1)
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-12)


def weighted_nms(
    detections: list[Detection], iou: float, overlap_boxes: np.ndarray | None = None
) -> list[Detection]:
    """MediaPipe's weighted non-maximum suppression; the result sorted by score, best first.

    Overlap is measured between the detections' boxes, or between ``overlap_boxes`` (n, 4)
    when given (the merged box is still the weighted mean of the detections' own boxes).

    ``cv2.dnn.NMSBoxes`` picks the survivors (greedy by score). It does not say which boxes
    each survivor suppressed, so the clusters are formed here: in score order, a survivor
    takes every not yet taken detection with IoU > ``iou``; its box and keypoints become the
    cluster's score-weighted mean, its score stays its own.
    """
    if not detections:
        return []
    boxes = np.array([d.box for d in detections], dtype=np.float64)
    scores = np.array([d.score for d in detections], dtype=np.float64)
    key = boxes if overlap_boxes is None else np.asarray(overlap_boxes, dtype=np.float64)
    xywh = np.hstack([key[:, :2], key[:, 2:] - key[:, :2]])
    keep = cv2.dnn.NMSBoxes(xywh.tolist(), scores.tolist(), 0.0, iou)
    keep = sorted(np.asarray(keep, dtype=int).ravel(), key=lambda i: -scores[i])
    overlap = box_iou(key, key)
    taken = np.zeros(len(detections), dtype=bool)
    merged = []
    for i in keep:
        members = np.flatnonzero(~taken & ((overlap[i] > iou) | (np.arange(len(taken)) == i)))
        taken[members] = True
        w = scores[members] / scores[members].sum()
        x0, y0, x1, y1 = (float(v) for v in w @ boxes[members])
        box = (x0, y0, x1, y1)
        keypoints = np.einsum("n,nkd->kd", w, np.stack([detections[m].keypoints for m in members]))
        merged.append(Detection(float(scores[i]), box, keypoints))
    return merged


def letterbox(image: np.ndarray, size: int = INPUT_SIZE) -> tuple[np.ndarray, np.ndarray]:
    """The image scaled into ``size``^2 with its aspect ratio kept, centred, black border.

    Returns the letterboxed uint8 image (size, size, 3) and the affine map (2, 3) from image
    px to letterbox px (pixel centres at integers on both sides). The image is first shrunk
    by an integer factor with box averaging, then resized bilinearly (factor < 2).
    """
    h, w = image.shape[:2]
    scale = min(size / w, size / h)
    rw, rh = max(1, round(w * scale)), max(1, round(h * scale))
    small, to_small = integer_shrink(image, 1.0 / scale)
    sh, sw = small.shape[:2]
    px, py = (size - rw) // 2, (size - rh) // 2
    out = np.zeros((size, size, 3), dtype=np.uint8)
    out[py : py + rh, px : px + rw] = cv2.resize(small, (rw, rh), interpolation=cv2.INTER_LINEAR)
    to_box = compose(resize_map(sw, sh, rw, rh), to_small)
    to_box[:, 2] += (px, py)
    return out, to_box


class PoseDetector:
    """The BlazePose detector on one image (or tile): RGB uint8 in, detections in px out."""

    def __init__(self, model: TfliteModel, min_score: float = 0.5, nms_iou: float = 0.3) -> None:
        if model.input_shape != (1, INPUT_SIZE, INPUT_SIZE, 3):
            raise ValueError(f"{model.path.name}: input {model.input_shape}, not a pose detector")
        self.model = model
        self.min_score = min_score
        self.nms_iou = nms_iou
        self._regressors = model.output_named_by_shape((len(ssd_anchor_centres()), 12))
        self._scores = model.output_named_by_shape((len(ssd_anchor_centres()), 1))

    def raw(self, image: np.ndarray) -> list[Detection]:
        """Detections above the score threshold before NMS, in px of ``image``."""
        boxed, to_box = letterbox(image)
        tensor = boxed.astype(np.float32)[None] * (2.0 / 255.0) - 1.0
        out = self.model(tensor)
        regressors = out[self._regressors][0].astype(np.float64)
        scores = sigmoid(
            np.clip(out[self._scores][0, :, 0].astype(np.float64), -SCORE_CLIP, SCORE_CLIP)
        )
        keep = np.flatnonzero(scores >= self.min_score)
        if keep.size == 0:
            return []
        anchors = ssd_anchor_centres()[keep]
        r = regressors[keep] / INPUT_SIZE
        centre = r[:, 0:2] + anchors
        half = r[:, 2:4] / 2
        keypoints = r[:, 4:].reshape(-1, NUM_KEYPOINTS, 2) + anchors[:, None, :]
        # normalised (edge convention) -> letterbox px (centre convention) -> image px
        inverse = cv2.invertAffineTransform(to_box)

        def to_image(p: np.ndarray) -> np.ndarray:
            return (p * INPUT_SIZE - 0.5) @ inverse[:, :2].T + inverse[:, 2]

        lo, hi = to_image(centre - half), to_image(centre + half)
        kps = to_image(keypoints.reshape(-1, 2)).reshape(-1, NUM_KEYPOINTS, 2)
        return [
            Detection(
                float(scores[i]),
                (float(lo[j][0]), float(lo[j][1]), float(hi[j][0]), float(hi[j][1])),
                kps[j],
            )
            for j, i in enumerate(keep)
        ]

    def __call__(self, image: np.ndarray) -> list[Detection]:
        """Detections in px of ``image`` (RGB uint8, (h, w, 3)) after weighted NMS, best first."""
        return weighted_nms(self.raw(image), self.nms_iou)
