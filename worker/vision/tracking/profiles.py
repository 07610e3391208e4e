"""Named settings profiles of a tracking run: ``profile("default")`` and ``profile("paper")``.

A profile is the pair (TrackingSettings, SegmentationSettings) that ``troupe track --profile``
and the benchmark suite (benchmarks/suite.py) run with.

``default`` is the settings classes' own defaults. ``paper`` is the paper's parameters (Liu et
al. TPAMI 2013) at full resolution everywhere, with every speed shortcut of the default that a
setting controls switched off. The settings the two profiles set differently (default -> paper):

* tracking: ``global.render_scale`` 0.25 -> 1.0, ``global.energy_mesh_vertices`` 1000 -> None,
  ``global.roi_margin_fraction`` 0.25 -> None (E_S of eq. (7) at full resolution, on the full
  mesh, over the whole image); ``global.occlusion`` "labels" -> "render" (eq. (8)'s I_B
  counts a model pixel unless another person's model lies in front of it there: the paper's
  B_c(Theta) "encodes the body parts of all persons", Fig. 4(b);
  ``worker.vision.tracking.occlusion``); ``local.max_contour_points_per_view`` 400 ->
  PAPER_ALL_CONTOUR_POINTS (all correspondences of eq. (3)); ``local.contour_render_side_px``
  192 -> None; ``refinement.displacement`` "normal" -> "free" (eq. (10) with free vertices; an
  accuracy choice, ``worker.vision.tracking.surface_refinement``);
  ``silhouettes.learned.mode`` "without_plate" -> "off" (learned person masks as the foreground
  of views without a plate, ``worker.vision.foreground.learned_masks``);
  ``local.keypoint_weight`` 0.5 -> 0 (the learned landmarks as joint rows of eq. (3),
  ``worker.vision.tracking.keypoint_rows``); ``local.retry_first_with_alpha_after`` True ->
  False (a rejected first iteration retried with alpha = 0.1, ``worker.vision.tracking.
  local_optimisation``); ``global.keypoint_weight`` 100 -> 0 and
  ``global.keypoint_misalignment_body`` 0.1 -> None, ``global.keypoint_test_replaces_contour``
  True -> False (the landmarks in eq. (9)'s fitness and
  beside eq. (5)'s test, ``worker.vision.tracking.keypoint_energy``);
  ``global.label_through_body_hinges`` True -> False (a rig's elbow, knee, wrist and ankle
  counted with the body's DoF in Fig. 3's labelling walk, ``worker.vision.tracking.
  misalignment``; the built-in human is labelled the same either way);
  ``local.prediction_gimbal_rcond`` 0.2 -> None (the AR prediction's null-space angle changes
  of a 3-DoF joint in gimbal lock dropped, ``worker.vision.tracking.prediction``);
  ``global.render_min_body_px`` 120 -> None (E_S's grid raised above render_scale until the
  person is 120 grid pixels tall; at render_scale 1.0 it never binds);
  ``global.local_after_global`` True -> False (the local optimisation of eq. (4) run again
  from the global optimisation's result, ``worker.vision.tracking.tracker``);
* segmentation: ``prior.grid_px`` 48 -> PAPER_FULL_RESOLUTION_PX, ``prior.proxy_faces``
  3000 -> 0, ``prior.roi_margin_px`` 12 -> PAPER_NO_CROP_MARGIN_PX,
  ``prior.contour_depth_scale`` 0.5 -> 1.0 (the shape prior of eq. (18)-(22) and the depth
  renders of Sec. 5.3 at full resolution, on the full mesh, uncropped); ``prior.weighting``
  "ess" -> "paper" (beta of eq. (21)); ``appearance.max_samples`` 1500 -> PAPER_ALL_PIXELS;
  ``appearance.warm_start`` True -> False (EM of eq. (16) from k-means++ every frame);
  ``mrf.max_cycles`` 8 -> PAPER_MRF_CYCLES; ``separation_margin_fraction`` 0.1 -> None (every
  frame segmented, ``worker.vision.segmentation.separation``).

Both profiles keep the paper's other parameters (15 annealing iterations, 20 h particles up to
300, lambda = 80 of eq. (8), alpha = 2.0 / 0.1 of eq. (4), 8 refinement iterations with alpha =
0.5 and lambda = 0.1, ``prior.n_samples`` 300) and make two additions to the paper:
``local.occlusion_margin_px`` 2 (no contour correspondence within 2 px of another person) and
``local.sift_min_inside_sizes`` 1 (SIFT keypoints whose blob reaches the silhouette edge are
dropped). No setting controls that the tracker reuses frame t's SIFT features and that the
shape prior's samples, depth renders, part maps, model outline and first labels are
rasterised with a z-buffer (``worker.vision.render.raster``) as the paper's OpenGL renders.

Each setting's reason and the measurements behind the additions: docs/notes/profiles.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from worker.vision.segmentation.settings import SegmentationSettings
from worker.vision.tracking.settings import TrackingSettings

ProfileName = Literal["default", "paper"]
#: The profiles ``profile`` knows, in the order they are reported.
PROFILES: tuple[ProfileName, ...] = ("default", "paper")

#: Shape-prior grid side of the paper profile, pixels: above any image side, so the grid is
#: the image's full resolution (``compute_shape_prior`` caps its scale at 1).
PAPER_FULL_RESOLUTION_PX = 100_000
#: Render-ROI margin of the paper profile, pixels: larger than any image, i.e. no crop.
PAPER_NO_CROP_MARGIN_PX = 100_000.0
#: Contour correspondences per view of the paper profile: every one found.
PAPER_ALL_CONTOUR_POINTS = 1_000_000
#: Pixels per colour mixture fit of the paper profile: more than any view has, i.e. all.
PAPER_ALL_PIXELS = 100_000_000
#: Alpha-expansion cycles of the paper profile at most: in effect until convergence.
PAPER_MRF_CYCLES = 1000


class ProfileError(ValueError):
    """An unknown profile name."""


@dataclass(frozen=True)
class Profile:
    """The settings of one profile: tracker (Sec. 4) and multi-person segmentation (Sec. 5)."""

    name: str
    tracking: TrackingSettings
    segmentation: SegmentationSettings


def _paper() -> Profile:
    default = TrackingSettings()
    tracking = default.model_copy(
        update={
            "global_": default.global_.model_copy(
                update={
                    "render_scale": 1.0,
                    "energy_mesh_vertices": None,  # the full template
                    "roi_margin_fraction": None,  # the whole image
                    "occlusion": "render",  # the joint projection of all persons
                    "keypoint_weight": 0.0,  # no learned landmarks in eq. (9)
                    "keypoint_misalignment_body": None,  # eq. (5) alone
                    "keypoint_test_replaces_contour": False,
                    "label_through_body_hinges": False,  # each joint's own DoF (Fig. 3)
                    "render_min_body_px": None,  # render_scale 1.0 already
                    "local_after_global": False,  # Algorithm 1 ends with eq. (6)
                }
            ),
            "local": default.local.model_copy(
                update={
                    "max_contour_points_per_view": PAPER_ALL_CONTOUR_POINTS,
                    "contour_render_side_px": None,  # full image resolution
                    "keypoint_weight": 0.0,  # no learned landmarks in eq. (3)
                    "retry_first_with_alpha_after": False,  # eq. (4)'s alpha = 2.0 only
                    "prediction_gimbal_rcond": None,  # the AR prediction as it is
                }
            ),
            "refinement": default.refinement.model_copy(update={"displacement": "free"}),
            "silhouettes": default.silhouettes.model_copy(
                update={"learned": default.silhouettes.learned.model_copy(update={"mode": "off"})}
            ),
        }
    )
    seg = SegmentationSettings()
    segmentation = seg.model_copy(
        update={
            "appearance": seg.appearance.model_copy(
                update={"max_samples": PAPER_ALL_PIXELS, "warm_start": False}
            ),
            "mrf": seg.mrf.model_copy(update={"max_cycles": PAPER_MRF_CYCLES}),
            "prior": seg.prior.model_copy(
                update={
                    "n_samples": 300,
                    "grid_px": PAPER_FULL_RESOLUTION_PX,
                    "proxy_faces": 0,
                    "roi_margin_px": PAPER_NO_CROP_MARGIN_PX,
                    "contour_depth_scale": 1.0,
                    "weighting": "paper",
                }
            ),
            "separation_margin_fraction": None,  # every frame segmented
        }
    )
    return Profile("paper", tracking, segmentation)


def profile(name: str) -> Profile:
    """The named profile ("default" or "paper"); ProfileError for any other name."""
    if name == "default":
        return Profile("default", TrackingSettings(), SegmentationSettings())
    if name == "paper":
        return _paper()
    raise ProfileError(f"unknown profile {name!r}; choose one of {list(PROFILES)}")
