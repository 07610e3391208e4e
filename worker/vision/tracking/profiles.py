"""Named settings profiles of a tracking run: ``profile("default")`` and ``profile("paper")``.

A profile is the pair (TrackingSettings, SegmentationSettings) that ``troupe track --profile``
and the benchmark suite (benchmarks/suite.py) run with.

``default`` is the settings classes' own defaults. ``paper`` is the paper's parameters (Liu et
al. TPAMI 2013) at full resolution everywhere, with every speed shortcut of the default that a
setting controls switched off. The shortcuts the default takes relative to the paper:

Tracking (worker/vision/tracking/settings.py)

* ``global.render_scale`` 0.25 -> 1.0: the silhouette renders of E_S, eq. (7), at a quarter of
  the image resolution; the paper renders at full resolution.
* ``global.energy_mesh_vertices`` 1000 -> None: E_S renders a copy of the template decimated
  to about 1000 vertices; None renders the full template mesh, as the paper.
* ``global.roi_margin_fraction`` 0.25 -> None: E_S is evaluated in a region of interest around
  the silhouette and the projected bodies (margin a quarter of the box's larger side); None
  evaluates it over the whole image, as the paper.
* ``local.max_contour_points_per_view`` 400 -> PAPER_ALL_CONTOUR_POINTS: contour
  correspondences of eq. (3) subsampled evenly to 400 per view; the paper keeps all of them.
* ``local.contour_render_side_px`` 192 -> None: the model contour of Sec. 4.1.1 is found on a
  render of about 192 px along the body box's longer side; None renders it at full image
  resolution.
* ``refinement.displacement`` "normal" -> "free": eq. (10) solved for a displacement of each
  vertex along its normal (an accuracy choice, not a speed one, though the system is a third
  the size); the paper's V^r is free, and its free vertices slide sideways along the surface
  (``worker.vision.tracking.surface_refinement``).

Segmentation (worker/vision/segmentation/settings.py)

* ``prior.grid_px`` 48 -> PAPER_FULL_RESOLUTION_PX: the shape prior's pose samples, eq. (18)-(22),
  rendered on a grid of 48 px along the model box's longer side; the paper renders them at
  image resolution (the grid is capped at full resolution, so a larger value is full).
* ``prior.proxy_faces`` 3000 -> 0: the samples render a decimated proxy of each body; 0 is the
  full template mesh.
* ``prior.roi_margin_px`` 12 -> PAPER_NO_CROP_MARGIN_PX: renders cropped to a region around
  the previous models; a margin larger than any image is no crop.
* ``prior.contour_depth_scale`` 0.5 -> 1.0: the per-person depth renders of Sec. 5.3 at half
  resolution.
* ``prior.weighting`` "ess" -> "paper": eq. (21) weights exp(-beta E_n) with beta picked for an
  effective sample size (an accuracy choice, not a speed one) -> beta = 1 per pixel as written.
* ``appearance.max_samples`` 1500 -> PAPER_ALL_PIXELS: each colour mixture of eq. (16) is
  fitted to 1500 pixels drawn at random; the paper fits the labelled pixels.
* ``appearance.warm_start`` True -> False: each frame's EM of eq. (16) starts from the previous
  frame's mixtures; the paper does not say how its EM starts, and the paper profile starts it
  afresh (k-means++) every frame, as a fit of the labelled pixels alone would.
* ``mrf.max_cycles`` 8 -> PAPER_MRF_CYCLES: alpha-expansion stops after 8 cycles over the
  labels at most; the paper runs it to convergence (it stops earlier when no move helps).
* ``separation_margin_fraction`` 0.1 -> None: a frame whose persons' widened boxes meet in no
  view is labelled by nearest box without the appearance fit, the prior and the MRF
  (``worker.vision.segmentation.separation``); the paper segments every frame.
* ``prior.n_samples`` is 300 in both (paper Sec. 6.2.2, Fig. 13).

Parameters that already are the paper's in both profiles: 15 annealing iterations, 20 h
particles up to 300 (Sec. 4.1.2), lambda = 80 of eq. (8), alpha = 2.0 / 0.1 of eq. (4),
8 refinement iterations with alpha = 0.5 and lambda = 0.1 (Sec. 4.2; each deforms the
previous one's result, ``refinement.iterate_from`` "previous"), front-face-culled
back-face swap (Sec. 5.2.2), contour relabelling (Sec. 5.3).

Additions to the paper that both profiles make (settings, the same value in both):

* ``local.occlusion_margin_px`` 2: with several persons, a model outline vertex within 2 px of
  another person's pixels gets no contour correspondence (eq. (3), and eq. (5)'s test); the
  paper says only that occlusions are handled explicitly. Without it the test flags limbs of
  the true pose (crossing, 3 persons x 4 cameras x 300 x 300: 4 of 9 person-frames; wrestle,
  12 cameras x 1000 x 1000: 3 of 14), which runs the global optimisation for nothing.
* ``local.sift_min_inside_sizes`` 1: SIFT keypoints closer to the person's silhouette edge
  than their own size are dropped. Their blob reaches the occluding contour, which does not
  move with the surface: on a turning head the whole dark disc of hair is such a blob, and its
  matches held the head back (salsa, 8 cameras x 1000 x 1000, 60 frames: head vertex error
  26.4 -> 7.6 mm). Its cost: a small person keeps few keypoints (walk, 1 person, 4 cameras x
  500 x 500, 4 frames: 1-8 of 56-80 per view, frames 1-3 at 34.4 / 11.7 / 5.8 mm against
  2.8 / 1.6 / 1.9 mm without the filter). Tried and not taken (2026-12-21): keeping at least
  15 keypoints per view (the smallest of the dropped ones) mended that bundle (2.4 / 3.8 /
  3.0 mm) and kept salsa's head (6.3 mm against 5.7 with the filter, 26.6 without, seed 0,
  wobble 1 cm), but on two walkers, 8 cameras x 500 x 500, 30 frames, seeds 1 and 2, it
  raised the mean joint error from 1.52 / 1.65 to 2.09 / 2.90 mm (one frame at 36.9 mm; no
  filter: 1.60 / 1.66 mm); dropping only blobs of at least 3 % of the silhouette's height
  left salsa's head at 12.8 mm.

What no setting controls, so that both profiles do it (listed so that a paper-profile number
is read with it in mind):

* the tracker reuses frame t's SIFT features (detected once per frame);
* the shape prior's samples, the per-person depth renders of Sec. 5.3, the appearance fit's
  part maps, the model outline of Sec. 4.1.1 and the first frame's labels from the templates
  (``model_labels.label_foreground``) are rasterised with a z-buffer
  (``worker.vision.render.raster``), as the paper's OpenGL renders, not ray-cast
  (``prior.renderer = "raycast"`` brings back ray casting for the samples).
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
                }
            ),
            "local": default.local.model_copy(
                update={
                    "max_contour_points_per_view": PAPER_ALL_CONTOUR_POINTS,
                    "contour_render_side_px": None,  # full image resolution
                }
            ),
            "refinement": default.refinement.model_copy(update={"displacement": "free"}),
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
