"""Learned per-person evidence: BlazePose landmarks and soft masks (MediaPipe's models, LiteRT).

Per person per view a region of interest (:class:`Roi`) goes in; 33 body landmarks in
full-image px with visibility, and the person's soft mask pasted into the full image, come
out (:class:`PersonEvidence`). :class:`LearnedEvidence` is the stage over the views of a
frame: the detector (tiled) where no ROI is given, a bounded thread pool, a per-frame cache.

Modules: ``models.py`` (the model files, their checksums and setup), ``runtime.py`` (a
thread-safe LiteRT model), ``roi.py`` (the rotated ROI), ``detector.py`` (anchors, decoding,
weighted NMS, letterbox), ``tiles.py`` (tiled detection), ``landmarks.py`` (crop, landmarks,
mask), ``evidence.py`` (the stage), ``settings.py``.
"""

from worker.vision.learned.detector import Detection, PoseDetector
from worker.vision.learned.evidence import FrameEvidence, LearnedEvidence, rois_from
from worker.vision.learned.landmarks import (
    LANDMARK_INDEX,
    LANDMARK_NAMES,
    PersonEvidence,
    PoseLandmarker,
)
from worker.vision.learned.models import ModelMissingError, install_models, model_dir, model_paths
from worker.vision.learned.roi import Roi
from worker.vision.learned.settings import LearnedSettings

__all__ = [
    "LANDMARK_INDEX",
    "LANDMARK_NAMES",
    "Detection",
    "FrameEvidence",
    "LearnedEvidence",
    "LearnedSettings",
    "ModelMissingError",
    "PersonEvidence",
    "PoseDetector",
    "PoseLandmarker",
    "Roi",
    "install_models",
    "model_dir",
    "model_paths",
    "rois_from",
]
