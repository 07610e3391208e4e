"""The Markdown report (docs/BENCHMARKS.md): sections of captioned tables, each stating the
machine and the command that produced it, and the time each section took."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from .machine import Machine


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A GitHub Markdown table; cells are str()-ed (format numbers before)."""
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


@dataclass
class Section:
    """One section of the report: its key (for --only), title, the command that reproduces
    it, Markdown blocks in order, plots (paths relative to the report) and its seconds."""

    key: str
    title: str
    command: str
    machine: Machine
    blocks: list[str] = field(default_factory=list)
    plots: list[str] = field(default_factory=list)
    seconds: float = 0.0
    data: dict = field(default_factory=dict)

    def text(self, paragraph: str) -> None:
        self.blocks.append(paragraph)

    def table(
        self,
        caption: str,
        header: Sequence[str],
        rows: Sequence[Sequence[object]],
        command: str | None = None,
    ) -> None:
        """A table with its caption, the machine and the command (default: the section's)."""
        self.blocks.append(
            f"**{caption}**  \n"
            f"Machine: {self.machine.describe()}  \n"
            f"Command: `{command or self.command}`\n\n" + markdown_table(header, rows)
        )

    def plot(self, relative: str, alt: str) -> None:
        self.plots.append(relative)
        self.blocks.append(f"![{alt}]({relative})")

    def markdown(self) -> str:
        return f"## {self.title}\n\n" + "\n\n".join(self.blocks) + "\n"


def write_report(
    path: Path,
    sections: Sequence[Section],
    *,
    machine: Machine,
    command: str,
    started: str,
    load: str,
    budget_rows: Sequence[Sequence[object]],
    notes: Sequence[str] = (),
) -> Path:
    """Write the whole report: header, time budget, then every section."""
    head = [
        "# Benchmarks",
        "",
        "Written by `benchmarks/suite.py` (`make bench`); every number below comes from the run "
        "that wrote this file. Do not edit by hand: rerun the command.",
        "",
        f"- Command: `{command}`",
        f"- Machine: {machine.describe()}",
        f"- Started: {started}; load average at the start: {load}",
        *[f"- {n}" for n in notes],
        "",
        "## Time budget",
        "",
        "Wall seconds per section, the synthesis of bundles within them (cached bundles cost "
        "nothing), and the CPU seconds of the suite and all its descendant processes (user + system, all "
        "threads; on a busy machine the wall seconds overstate what a quiet one takes).",
        "",
        markdown_table(("section", "wall s", "of which synthesis s", "CPU s"), budget_rows),
        "",
    ]
    body = "\n".join(s.markdown() for s in sections)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(head) + "\n" + body)
    return path
