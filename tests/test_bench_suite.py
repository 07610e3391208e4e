"""Smoke test of the benchmark suite (benchmarks/suite.py): one tiny section with --quick into
a temporary folder writes the Markdown report with its tables, machine and command line, and
the plots folder. Timings are not asserted (benchmarks are not tests)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SUITE = REPO / "benchmarks" / "suite.py"

#: Seconds the quick section may take before the test gives up (a hang, not a timing check).
SUITE_TIMEOUT_S = 300


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory) -> tuple[str, Path, subprocess.CompletedProcess]:
    tmp = tmp_path_factory.mktemp("bench")
    docs = tmp / "docs"
    result = subprocess.run(
        [sys.executable, str(SUITE), "--quick", "--only", "stages", "--docs", str(docs),
         "--work", str(tmp / "work")],
        cwd=REPO, capture_output=True, text=True, timeout=SUITE_TIMEOUT_S, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return (docs / "BENCHMARKS.md").read_text(), docs, result


def test_report_has_the_command_line_and_the_machine(quick_report) -> None:
    text, _, _ = quick_report
    assert text.startswith("# Benchmarks")
    assert "Command: `python benchmarks/suite.py --quick --only stages" in text
    cpu = next(
        (ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
         if ln.lower().startswith("model name")),
        None,
    ) if Path("/proc/cpuinfo").exists() else None  # fmt: skip
    if cpu:
        assert cpu in text
    assert "cores" in text and "GiB RAM" in text


def test_report_has_the_budget_and_the_section_tables(quick_report) -> None:
    text, _, result = quick_report
    assert "## Time budget" in text
    assert "| section | wall s | of which synthesis s | CPU s |" in text
    assert "## Seconds per frame per stage" in text
    table = text.split("## Seconds per frame per stage", 1)[1]
    assert "| stage |" in table
    for stage in ("local", "refinement", "frame (wall)"):
        assert f"| {stage} |" in table, stage
    # every table of the section carries the machine and the command that reproduces it
    assert table.count("Machine: ") == table.count("| stage |")
    assert "`python benchmarks/suite.py --quick --only stages`" in table
    assert "[suite] section stages:" in result.stdout


def test_results_json_is_written(quick_report) -> None:
    _, docs, _ = quick_report
    import json

    data = json.loads((docs / "benchmarks" / "results.json").read_text())
    assert set(data) == {"stages"}
    (runs,) = data["stages"].values()
    assert runs["local"] and all(s >= 0 for s in runs["local"])


# ---------------------------------------------------------------------- the profiles
def test_default_profile_is_the_settings_defaults() -> None:
    from worker.vision.segmentation.settings import SegmentationSettings
    from worker.vision.tracking.profiles import profile
    from worker.vision.tracking.settings import TrackingSettings

    p = profile("default")
    assert p.tracking == TrackingSettings()
    assert p.segmentation == SegmentationSettings()
    # the shortcuts that were module constants keep their values (default results unchanged)
    assert p.tracking.global_.energy_mesh_vertices == 1000
    assert p.tracking.global_.roi_margin_fraction == 0.25
    assert p.tracking.local.contour_render_side_px == 192


def test_paper_profile_switches_every_settable_shortcut_off() -> None:
    from worker.vision.tracking.profiles import profile

    p = profile("paper")
    assert p.tracking.global_.render_scale == 1.0
    assert p.tracking.local.max_contour_points_per_view >= 100_000
    assert p.tracking.global_.energy_mesh_vertices is None  # E_S renders the full template
    assert p.tracking.global_.roi_margin_fraction is None  # E_S over the whole image
    assert p.tracking.local.contour_render_side_px is None  # contour render at full resolution
    prior = p.segmentation.prior
    assert prior.n_samples == 300
    assert prior.grid_px >= 10_000  # above any image side: full resolution
    assert prior.proxy_faces == 0  # the full meshes
    assert prior.roi_margin_px >= 10_000  # no crop
    assert prior.contour_depth_scale == 1.0
    assert prior.weighting == "paper"
    assert p.segmentation.appearance.max_samples >= 10**7  # every labelled pixel
    assert p.segmentation.mrf.max_cycles >= 100  # until convergence
    assert p.segmentation.separation_margin_fraction is None  # every frame segmented
    # the paper's own parameters are kept (Sec. 4.1.2, 4.2)
    assert p.tracking.global_.iterations == 15 and p.tracking.global_.max_particles == 300
    assert p.tracking.refinement.iterations == 8
    # the settings survive the round trip through tracks.json
    dumped = p.tracking.model_dump(by_alias=True, mode="json")
    assert type(p.tracking).model_validate(dumped) == p.tracking


def test_unknown_profile_is_refused() -> None:
    from worker.vision.tracking.profiles import ProfileError, profile

    with pytest.raises(ProfileError, match="unknown profile 'fast'"):
        profile("fast")


# ---------------------------------------------------------------------- the log-log fit
def test_power_fit_recovers_the_exponent() -> None:
    sys.path.insert(0, str(REPO / "benchmarks"))
    from suite.fit import FitError, power_fit

    x = [4.0, 8.0, 12.0]
    fit = power_fit(x, [0.3 * v**0.8 for v in x])
    assert abs(fit.exponent - 0.8) < 1e-9 and abs(fit.coefficient - 0.3) < 1e-9
    assert fit.at_most_linear
    assert not power_fit([1, 2, 3], [1, 4.1, 9.2]).at_most_linear
    with pytest.raises(FitError):
        power_fit([1.0], [1.0])
    with pytest.raises(FitError):
        power_fit([1.0, 2.0], [0.0, 1.0])


# ---------------------------------------------------------------------- the suite's bundles
def test_profile_comparison_runs_at_the_papers_resolution() -> None:
    """Issue 7: the profiles are compared on two hugging persons at the paper's two-person
    image size (Table 1: 1296 x 972 px), apart from the small pair of Fig. 12."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    from suite import config

    full = config.full()
    spec = full.profiles
    assert (spec.width, spec.height) == (1296, 972)
    assert spec.persons == 2 and spec.motion == "hug"
    assert spec.frames >= 2  # frame 0 is the given pose: at least one timed frame
    assert (full.pair.width, full.pair.height) == (300, 300)  # Fig. 12 and the stage table
    assert config.quick().profiles.pixels <= full.pair.pixels  # --quick stays small
