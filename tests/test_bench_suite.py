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
