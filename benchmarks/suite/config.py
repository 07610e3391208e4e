"""The fixed suite: which bundles (named by their options and seed) each section runs, at the
full size (``make bench``, sized for <= 25 minutes on a quiet 2-core machine) and at the quick
size (``--quick``: tiny images, for a smoke test)."""

from __future__ import annotations

from dataclasses import dataclass

from .runs import BundleSpec

#: Seed of every synthetic bundle of the suite.
SUITE_SEED = 0
#: Image size of the paper's two-person sequences (Hug among them: Table 1, 11 cameras), px.
PAPER_WIDTH_PX, PAPER_HEIGHT_PX = 1296, 972
#: Cameras and frames of the profile comparison at that size: the paper profile costs about
#: 170 CPU s per frame there with 4 cameras (measured, mostly the segmentation's
#: per-view work), so 6 cameras and 3 frames (2 timed) keep the section near 9 minutes of the
#: suite's 25.
PROFILES_CAMERAS, PROFILES_FRAMES = 6, 3


@dataclass(frozen=True)
class SuiteConfig:
    """Sizes of every section.

    ablation_args / segmentation_args / learned_args: arguments of bench_ablation.py /
    bench_segmentation.py / bench_learned.py.
    samples: n of Fig. 13. pair: the two-person bundle of Fig. 12 (and the stage table).
    profiles: the two-person bundle of the default-against-paper profile comparison, at the
    paper's resolution (the default's shortcuts only pay off on bodies larger than their
    fixed render sides).
    stages: the bundles of the per-stage table (runs shared with the other sections).
    cameras / persons / resolution: the scaling sweeps (one bundle per point); persons: walkers
    apart in every view (their frames are labelled without the MRF,
    worker/vision/segmentation/separation.py); persons_crossing: persons crossing in front of each
    other (every frame segmented).
    service: the bundle of the worker-count jobs; jobs queued per worker count; worker counts.
    """

    ablation_args: tuple[str, ...]
    segmentation_args: tuple[str, ...]
    samples: tuple[int, ...]
    pair: BundleSpec
    profiles: BundleSpec
    stages: tuple[BundleSpec, ...]
    cameras: tuple[BundleSpec, ...]
    persons: tuple[BundleSpec, ...]
    persons_crossing: tuple[BundleSpec, ...]
    resolution: tuple[BundleSpec, ...]
    service: BundleSpec
    service_jobs: int
    worker_counts: tuple[int, ...]
    learned_args: tuple[str, ...] = ("--frames", "11")


def _sweep(base: BundleSpec, **values: list) -> tuple[BundleSpec, ...]:
    ((name, items),) = values.items()
    out = []
    for v in items:
        if name == "resolution":
            out.append(BundleSpec(**{**base.__dict__, "width": v[0], "height": v[1]}))
        else:
            out.append(BundleSpec(**{**base.__dict__, name: v}))
    return tuple(out)


def full() -> SuiteConfig:
    """``make bench``."""
    single = BundleSpec(persons=1, cameras=4, width=500, height=500, frames=4, seed=SUITE_SEED)
    crowd = BundleSpec(persons=1, cameras=4, width=300, height=300, frames=4, seed=SUITE_SEED)
    pair = BundleSpec(
        persons=2, cameras=4, width=300, height=300, frames=4, motion="hug", seed=SUITE_SEED
    )
    paper_pair = BundleSpec(
        persons=2, cameras=PROFILES_CAMERAS, width=PAPER_WIDTH_PX, height=PAPER_HEIGHT_PX,
        frames=PROFILES_FRAMES, motion="hug", seed=SUITE_SEED,
    )  # fmt: skip
    return SuiteConfig(
        ablation_args=(
            "--frames", "6", "--size", "300", "--cameras", "4", "--motion", "dance",
            "--seed", str(SUITE_SEED),
        ),
        segmentation_args=(
            "--motion", "hug", "--size", "300", "--cameras", "4", "--frames", "4,8",
            "--seed", str(SUITE_SEED),
        ),
        samples=(25, 50, 100, 200, 300),
        pair=pair,
        profiles=paper_pair,
        stages=(single, pair),
        cameras=_sweep(single, cameras=[4, 8, 12]),
        persons=_sweep(crowd, persons=[1, 2, 3]),
        persons_crossing=_sweep(
            BundleSpec(**{**crowd.__dict__, "motion": "crossing"}), persons=[1, 2, 3]
        ),
        resolution=_sweep(single, resolution=[(500, 500), (1000, 1000), (1296, 972)]),
        service=BundleSpec(persons=1, cameras=4, width=200, height=200, frames=5, seed=SUITE_SEED),
        service_jobs=4,
        worker_counts=(1, 2, 4),
    )  # fmt: skip


def quick() -> SuiteConfig:
    """``--quick``: the same sections at small sizes (numbers only show that it runs). Not
    smaller: at 96 x 96 px the misalignment test of eq. (5) fired in every frame, and the
    global optimisation made those runs slower than at 300 x 300."""
    single = BundleSpec(persons=1, cameras=4, width=240, height=240, frames=3, seed=SUITE_SEED)
    pair = BundleSpec(
        persons=2, cameras=4, width=240, height=240, frames=3, motion="hug", seed=SUITE_SEED
    )
    return SuiteConfig(
        ablation_args=(
            "--frames", "3", "--size", "240", "--cameras", "4", "--motion", "dance",
            "--seed", str(SUITE_SEED), "--variants", "local", "local+global",
        ),
        segmentation_args=(
            "--motion", "hug", "--size", "240", "--cameras", "4", "--frames", "2",
            "--seed", str(SUITE_SEED),
        ),
        samples=(10, 30),
        pair=pair,
        profiles=pair,  # not at the paper's size: its paper-profile frame costs minutes
        stages=(single,),
        cameras=_sweep(single, cameras=[4, 6]),
        persons=_sweep(single, persons=[1, 2]),
        persons_crossing=_sweep(
            BundleSpec(**{**single.__dict__, "motion": "crossing"}), persons=[1, 2]
        ),
        resolution=_sweep(single, resolution=[(240, 240), (320, 240)]),
        service=BundleSpec(persons=1, cameras=4, width=200, height=200, frames=2, seed=SUITE_SEED),
        service_jobs=2,
        worker_counts=(1, 2),
        learned_args=("--frames", "3"),
    )  # fmt: skip
