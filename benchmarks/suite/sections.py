"""The sections of the suite. Each takes the Context and returns a report Section; the
sections that have a benchmark script of their own run it with --json (suite.scripts), the
others measure tracking runs (suite.runs), cached per bundle and settings within one run."""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from worker.vision.tracking.profiles import PROFILES, profile

from . import plots
from .config import PAPER_HEIGHT_PX, PAPER_WIDTH_PX, SuiteConfig
from .fit import FitError, PowerFit, power_fit
from .machine import Machine
from .report import Section
from .runs import (
    SEGMENTATION_STAGE,
    BundleSpec,
    TrackRun,
    ensure_bundle,
    track_run,
    tree_cpu_s,
)
from .scripts import run_script
from .service import worker_counts

#: Acceptance of the default profile against the paper profile: least speed-up, times.
TARGET_SPEEDUP = 20.0
MAX_JOINT_ERROR_LOSS_MM = 1.0
MAX_LABEL_ACCURACY_LOSS_PERCENT = 0.2


@dataclass
class Context:
    """Shared by the sections of one run: config, folders, machine, the suite's command line
    (for --only), and the runs and synthesis seconds so far."""

    config: SuiteConfig
    work: Path
    docs: Path
    plots_dir: Path
    machine: Machine
    base_command: str
    runs: dict[tuple, TrackRun] = field(default_factory=dict)
    synth_s: float = 0.0

    def command(self, key: str) -> str:
        return f"{self.base_command} --only {key}"

    def section(self, key: str, title: str) -> Section:
        return Section(key, title, self.command(key), self.machine)

    def bundle(self, spec: BundleSpec) -> Path:
        path, seconds = ensure_bundle(self.work, spec)
        if seconds:
            print(f"[suite]   synthesised {spec.name} in {seconds:.0f} s", flush=True)
        self.synth_s += seconds
        return path

    def run(
        self,
        spec: BundleSpec,
        profile_name: str = "default",
        persons: tuple[str, ...] = (),
        processes: int | None = None,
    ) -> TrackRun:
        """Track ``spec``'s bundle with a profile (and only ``persons``; ``processes``
        overriding the profile's ``tracking.processes``), once per suite run."""
        key = (spec.name, profile_name, persons, processes)
        if key not in self.runs:
            bundle = self.bundle(spec)
            chosen = profile(profile_name)
            label = f"{profile_name}{' ' + '+'.join(persons) if persons else ''}"
            if processes is not None:
                chosen = replace(
                    chosen,
                    tracking=chosen.tracking.model_copy(update={"processes": processes}),
                )
                label += f" processes={processes}"
            out = self.work / "tracks" / spec.name / label.replace(" ", "_")
            self.runs[key] = track_run(
                bundle,
                out,
                label,
                settings=chosen.tracking,
                segmentation=chosen.segmentation,
                persons=list(persons) or None,
            )
            print(
                f"[suite]   tracked {spec.name} ({label}): {self.runs[key].median_s:.2f} s/frame",
                flush=True,
            )
        return self.runs[key]

    def plot_path(self, name: str) -> tuple[Path, str]:
        path = self.plots_dir / name
        return path, path.relative_to(self.docs).as_posix()


def _f(x: float | None, digits: int = 2) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def _pct(x: float | None, digits: int = 2) -> str:
    return "n/a" if x is None else f"{100 * x:.{digits}f}"


# ---------------------------------------------------------------------- Fig. 10 / 16
def ablation(ctx: Context) -> Section:
    sec = ctx.section("ablation", "Optimisation schemes (paper Fig. 10 / Fig. 16)")
    with tempfile.TemporaryDirectory(dir=ctx.work) as tmp:
        res = run_script("bench_ablation.py", list(ctx.config.ablation_args), Path(tmp) / "a.json")
    rows = res.data
    sec.text(
        "Algorithm 1's stages switched on and off on one one-person bundle "
        f"(`bench_ablation.py {' '.join(ctx.config.ablation_args)}`; frame 0 left out): "
        "local optimisation only, particle-based global optimisation only (every frame, whole "
        "space), local + global (the paper), each with and without surface refinement."
    )
    sec.table(
        "Joint and vertex error and seconds per frame per optimisation scheme",
        ("scheme", "joint mm mean ± std", "vertex mm mean ± std", "lost", "global ran",
         "s/frame (median)"),
        [
            (name, f"{r['joint_mean']:.1f} ± {r['joint_std']:.1f}",
             f"{r['vertex_mean']:.1f} ± {r['vertex_std']:.1f}", r["lost"],
             f"{100 * r['global_share']:.0f} %", f"{r['median_s']:.2f}")
            for name, r in rows.items()
        ],
        command=res.command,
    )  # fmt: skip
    names = list(rows)
    path, rel = ctx.plot_path("fig10_schemes.png")
    plots.bars(
        path,
        names,
        {"joint error": [rows[n]["joint_mean"] for n in names]},
        "joint error, mm",
        "Fig. 10/16: optimisation schemes (mean ± std over frames and joints)",
        errors={"joint error": [rows[n]["joint_std"] for n in names]},
    )
    sec.plot(rel, "joint error per optimisation scheme")
    path, rel = ctx.plot_path("fig10_seconds.png")
    plots.bars(
        path,
        names,
        {"s/frame": [rows[n]["median_s"] for n in names]},
        "seconds per frame",
        "Fig. 10/16: seconds per frame (median)",
    )
    sec.plot(rel, "seconds per frame per optimisation scheme")
    sec.data = rows
    return sec


# ---------------------------------------------------------------------- Fig. 13 / 14
def _segmentation_rows(results: dict) -> list[tuple]:
    return [
        (
            name,
            _pct(r["label_accuracy"]["overall"], 3),
            _pct(min(r["label_accuracy"]["per_camera"].values()), 3),
            r["identity_swaps"],
            _f(r["wall_s"]["prior"]),
            _f(r["wall_s"]["views"]),
            _f(r["wall_s"]["appearance"]),
        )
        for name, r in results.items()
    ]


_SEG_HEADER = (
    "setting", "label accuracy %", "worst camera %", "identity swaps", "prior s", "views s",
    "appearance s",
)  # fmt: skip


def samples(ctx: Context) -> Section:
    sec = ctx.section("samples", "Shape-prior samples n (paper Fig. 13)")
    args = [*ctx.config.segmentation_args, "--cache", str(ctx.work / "segmentation")]
    args += ["--samples", ",".join(str(n) for n in ctx.config.samples)]
    with tempfile.TemporaryDirectory(dir=ctx.work) as tmp:
        res = run_script("bench_segmentation.py", args, Path(tmp) / "s.json")
    results = res.data["results"]
    sec.text(
        "Labelling accuracy of the multi-person segmentation (paper Sec. 6.2.2: foreground pixels "
        "labelled with their true person) against the number n of pose samples of the shape "
        "prior, eq. (18)-(22); every frame is segmented given the ground-truth persons of the "
        "previous frame. `default` is n = "
        f"{res.data['settings']['prior']['n_samples']}."
    )
    sec.table("Labelling accuracy and seconds per frame against n", _SEG_HEADER,
              _segmentation_rows(results), command=res.command)  # fmt: skip
    ns = [k for k in results if k.startswith("n=")]
    path, rel = ctx.plot_path("fig13_samples.png")
    accs = [100 * results[k]["label_accuracy"]["overall"] for k in ns]
    plots.bars(
        path,
        [k.removeprefix("n=") for k in ns],
        {"label accuracy": accs},
        "labelling accuracy, %",
        "Fig. 13: accuracy against shape-prior samples n",
        ylim=(max(0.0, min(accs, default=0) - 2.0), 100.0),
    )
    sec.plot(rel, "labelling accuracy against n")
    sec.data = results
    return sec


def appearance(ctx: Context) -> Section:
    sec = ctx.section("appearance", "Appearance model against shape prior (paper Fig. 14)")
    args = [*ctx.config.segmentation_args, "--cache", str(ctx.work / "segmentation"), "--ablation"]
    with tempfile.TemporaryDirectory(dir=ctx.work) as tmp:
        res = run_script("bench_segmentation.py", args, Path(tmp) / "s.json")
    results = res.data["results"]
    sec.text(
        "The unary term of eq. (17) with only the appearance model (per-part colour GMMs), only "
        "the 3D shape prior, or both; the same frames and ground-truth previous persons as Fig. 13."
    )
    sec.table("Labelling accuracy per unary term", _SEG_HEADER, _segmentation_rows(results),
              command=res.command)  # fmt: skip
    names = [k for k in ("appearance only", "shape prior only", "both") if k in results]
    accs = [100 * results[k]["label_accuracy"]["overall"] for k in names]
    path, rel = ctx.plot_path("fig14_appearance_prior.png")
    plots.bars(
        path,
        names,
        {"label accuracy": accs},
        "labelling accuracy, %",
        "Fig. 14: appearance only, shape prior only, both",
        ylim=(max(0.0, min(accs, default=0) - 5.0), 100.0),
    )
    sec.plot(rel, "labelling accuracy per unary term")
    sec.data = results
    return sec


# ---------------------------------------------------------------------- Fig. 12
def segmentation(ctx: Context) -> Section:
    sec = ctx.section("segmentation", "Tracking with and without segmentation (paper Fig. 12)")
    spec = ctx.config.pair
    with_seg = ctx.run(spec)
    pids = sorted(with_seg.per_person_mm)
    alone = {pid: ctx.run(spec, persons=(pid,)) for pid in pids}
    sec.text(
        f"Bundle `{spec.name}` ({spec.describe()}). With segmentation: every view is segmented "
        "into the persons (Sec. 5) and each person is tracked on his own label map. Without: "
        "each person is tracked alone on the whole foreground silhouette (it holds the other "
        "person too), as a single-person tracker would. Frame 0 left out."
    )
    rows = [
        ("with segmentation", *(_f(with_seg.per_person_mm[p], 1) for p in pids),
         _f(with_seg.joint_error_mm, 1), with_seg.lost_frames,
         _pct(with_seg.label_accuracy), _f(with_seg.median_s))
    ]  # fmt: skip
    worst_lost = sum(a.lost_frames for a in alone.values())
    mean_alone = float(np.mean([a.joint_error_mm for a in alone.values()]))
    rows.append(
        ("without segmentation", *(_f(alone[p].joint_error_mm, 1) for p in pids),
         _f(mean_alone, 1), worst_lost, "n/a",
         _f(sum(a.median_s for a in alone.values())))
    )  # fmt: skip
    sec.table(
        "Mean joint error per person (mm) with and without the multi-person segmentation",
        ("run", *(f"{p} mm" for p in pids), "mean mm", "lost frames", "label accuracy %",
         "s/frame (median)"),
        rows,
    )  # fmt: skip
    path, rel = ctx.plot_path("fig12_segmentation.png")
    plots.bars(
        path,
        pids,
        {
            "with segmentation": [with_seg.per_person_mm[p] for p in pids],
            "without": [alone[p].joint_error_mm for p in pids],
        },
        "mean joint error, mm",
        "Fig. 12: tracking with and without segmentation",
    )
    sec.plot(rel, "joint error with and without segmentation")
    sec.data = {"with": with_seg.to_dict(), "without": {p: a.to_dict() for p, a in alone.items()}}
    return sec


# ---------------------------------------------------------------------- profiles
def _verdict(default: TrackRun, paper: TrackRun) -> list[str]:
    speedup = paper.median_s / default.median_s
    cpu_speedup = paper.median_cpu_s / default.median_cpu_s
    joint_loss = default.joint_error_mm - paper.joint_error_mm
    lines = [
        f"Speed-up of the default over the paper profile: {speedup:.1f}x in wall seconds, "
        f"{cpu_speedup:.1f}x in CPU seconds (target {TARGET_SPEEDUP:.0f}x, judged on the wall "
        "seconds: "
        + ("met)." if speedup >= TARGET_SPEEDUP else
           f"missed by a factor {TARGET_SPEEDUP / speedup:.1f}).")
    ]  # fmt: skip
    lines.append(
        f"Joint error default - paper: {joint_loss:+.2f} mm (limit +{MAX_JOINT_ERROR_LOSS_MM:g} "
        "mm: "
        + ("met)." if joint_loss <= MAX_JOINT_ERROR_LOSS_MM else
           f"missed by {joint_loss - MAX_JOINT_ERROR_LOSS_MM:.2f} mm).")
    )  # fmt: skip
    if default.label_accuracy is not None and paper.label_accuracy is not None:
        loss = 100 * (paper.label_accuracy - default.label_accuracy)
        lines.append(
            f"Labelling accuracy paper - default: {loss:+.3f} percentage points (limit "
            f"{MAX_LABEL_ACCURACY_LOSS_PERCENT:g}: "
            + ("met)." if loss <= MAX_LABEL_ACCURACY_LOSS_PERCENT else
               f"missed by {loss - MAX_LABEL_ACCURACY_LOSS_PERCENT:.3f} points).")
        )  # fmt: skip
    return lines


def profiles(ctx: Context) -> Section:
    sec = ctx.section("profiles", "Default profile against the paper profile")
    spec = ctx.config.profiles
    runs = {name: ctx.run(spec, name) for name in PROFILES}
    sec.text(
        f"Both profiles of `worker/vision/tracking/profiles.py` on bundle `{spec.name}` "
        f"({spec.describe()}), in the same run; the paper's two-person footage (Hug among it) "
        f"is {PAPER_WIDTH_PX}x{PAPER_HEIGHT_PX} (its Table 1), the size at which the default's "
        "fixed-side renders are shortcuts (on small images they are not). `paper`: the "
        "paper's parameters at full "
        "resolution (E_S renders the full template mesh at scale 1 over the whole image, the "
        "model contour found on a full-resolution render, every contour correspondence, the "
        "shape prior at image resolution with the full meshes, no render crop, n = 300, "
        "eq. (21) weights as written); `default`: the speed shortcuts (see the profiles "
        "module). Frame 0 left out; "
        "labelling accuracy over the foreground pixels of the label maps the persons were "
        "tracked on. CPU s: CPU seconds per frame of the tracking process and its worker processes (all threads), which a busy "
        "machine inflates less than the wall seconds."
    )
    d = runs["default"]
    sec.table(
        "Accuracy and seconds per frame of both profiles",
        ("profile", "joint mm mean", "p95 of frame means mm", "lost", "label accuracy %",
         "s/frame (median)", "s/frame (mean)", "CPU s/frame (median)", "paper s / profile s",
         "paper CPU s / profile CPU s"),
        [
            (name, _f(r.joint_error_mm), _f(r.joint_error_p95_mm), r.lost_frames,
             _pct(r.label_accuracy, 3), _f(r.median_s), _f(r.mean_s), _f(r.median_cpu_s),
             _f(runs["paper"].median_s / r.median_s, 1),
             _f(runs["paper"].median_cpu_s / r.median_cpu_s, 1))
            for name, r in runs.items()
        ],
    )  # fmt: skip
    for line in _verdict(d, runs["paper"]):
        sec.text(line)
    sec.data = {k: r.to_dict() for k, r in runs.items()}
    return sec


# ---------------------------------------------------------------------- stages
def stages(ctx: Context) -> Section:
    sec = ctx.section("stages", "Seconds per frame per stage")
    chosen = list(ctx.config.stages)
    # In-process: with worker processes the persons' stages overlap in time.
    runs = {spec.name: ctx.run(spec, processes=1) for spec in chosen}
    names = sorted({s for r in runs.values() for s in r.stage_s})
    rows = []
    for stage in names:
        row = [stage]
        for r in runs.values():
            v = np.asarray(r.stage_s.get(stage, [0.0]))
            total = float(np.sum(r.frame_s)) or 1.0
            row.append(f"{np.median(v):.3f} ({100 * v.sum() / total:.0f} %)")
        rows.append(row)
    rows.append(["frame (wall)", *(f"{r.median_s:.3f}" for r in runs.values())])
    sec.text(
        "Median seconds per frame of each stage of Algorithm 1 (summed over the persons) and its "
        "share of the frame time, default profile run in-process (`tracking.processes` = 1, "
        "so that the persons' stages do not overlap in time; the other sections run the "
        f"default, one worker process per person, at most two per core). `{SEGMENTATION_STAGE}`: the frame's time "
        "outside the persons' Algorithm 1 (the multi-person segmentation of Sec. 5, reading the "
        "images). Bundles: " + "; ".join(f"`{s.name}` ({s.describe()})" for s in chosen) + "."
    )
    sec.table("Seconds per frame per stage (median, share)", ("stage", *runs), rows)
    sec.data = {k: r.stage_s for k, r in runs.items()}
    return sec


# ---------------------------------------------------------------------- scaling
#: name -> (SuiteConfig attribute, size of a bundle, size axis label, table label of a bundle)
_SWEEPS: dict[str, tuple[str, Callable[[BundleSpec], float], str, Callable[[BundleSpec], str]]] = {
    "cameras": ("cameras", lambda s: float(s.cameras), "cameras", lambda s: str(s.cameras)),
    "persons": ("persons", lambda s: float(s.persons), "persons", lambda s: str(s.persons)),
    "persons, crossing": (
        "persons_crossing", lambda s: float(s.persons), "persons", lambda s: str(s.persons)
    ),
    "resolution": (
        "resolution", lambda s: s.pixels / 1e6, "megapixels per image",
        lambda s: f"{s.width}x{s.height}",
    ),
}  # fmt: skip


def scaling(ctx: Context) -> Section:
    sec = ctx.section("scaling", "Time per frame against cameras, persons and resolution")
    sec.text(
        "Seconds per frame (median of the frames after frame 0, default profile) with one "
        "quantity varied at a time, and the exponent k of seconds ~ size^k fitted by least "
        "squares on log-log axes (resolution: size = pixels per image). The issue asks that "
        "time grow no faster than linearly, i.e. k <= 1. Two persons sweeps: `walk`, persons "
        "on a circle (two of them stay apart in every view, so that their frames are labelled "
        "by nearest person without the appearance fit, the shape prior and the MRF, "
        "`worker/vision/segmentation/separation.py`; three overlap in the views and are segmented "
        "in full); `crossing`, persons who cross in front of each other, so that every frame "
        "is segmented in full. The judged exponent is that of the wall seconds. Beside it, the "
        "CPU seconds per frame (this process and its workers, all threads) and their exponent: "
        "the default runs one worker process per person (at most two per core), so on a 2-core "
        "machine two persons are tracked side by side at the wall cost of one while three "
        "share the two cores, which bends the wall curve of the persons sweeps; the CPU "
        "seconds measure the work itself."
    )
    fits = []
    data = {}
    for key, (attr, size_of, xlabel, label) in _SWEEPS.items():
        specs = getattr(ctx.config, attr)
        runs = [ctx.run(s) for s in specs]
        x = [size_of(s) for s in specs]
        y = [r.median_s for r in runs]
        y_cpu = [r.median_cpu_s for r in runs]
        fit, fit_cpu = _power_fit_or_none(x, y), _power_fit_or_none(x, y_cpu)
        sec.table(
            f"Seconds per frame against {key}",
            (xlabel if key != "resolution" else key, "bundle", "s/frame (median)",
             "CPU s/frame (median)", "joint mm mean", "label accuracy %"),
            [
                (label(s), f"`{s.name}`", _f(r.median_s, 3), _f(r.median_cpu_s, 3),
                 _f(r.joint_error_mm, 1), _pct(r.label_accuracy))
                for s, r in zip(specs, runs, strict=True)
            ],
        )  # fmt: skip
        fits.append((key, xlabel, *_fit_cells(fit), *_fit_cells(fit_cpu)))
        path, rel = ctx.plot_path(f"scaling_{attr}.png")
        plots.loglog(
            path,
            {"wall": (x, y, fit), "CPU": (x, y_cpu, fit_cpu)},
            xlabel,
            f"seconds per frame against {key}",
        )
        sec.plot(rel, f"seconds per frame against {key}")
        data[attr] = {
            "x": x,
            "seconds": y,
            "exponent": fit.exponent if fit else None,
            "cpu_seconds": y_cpu,
            "cpu_exponent": fit_cpu.exponent if fit_cpu else None,
        }
    sec.table(
        "Fitted growth exponents (log-log least squares)",
        ("varied", "size", "exponent k (wall)", "std. error", "k <= 1 (at most linear)",
         "exponent k (CPU)", "std. error (CPU)", "k <= 1 (CPU)"),
        fits,
    )  # fmt: skip
    sec.data = data
    return sec


def _power_fit_or_none(x: list[float], y: list[float]) -> PowerFit | None:
    try:
        return power_fit(x, y)
    except FitError:
        return None


def _fit_cells(fit: PowerFit | None) -> tuple[str, str, str]:
    """Exponent, its standard error and whether it is at most linear, as table cells."""
    if fit is None:
        return "n/a", "n/a", "n/a"
    return _f(fit.exponent), _f(fit.stderr), "yes" if fit.at_most_linear else "no"


# ---------------------------------------------------------------------- workers
def workers(ctx: Context) -> Section:
    sec = ctx.section("workers", "Throughput against worker processes (the service)")
    spec = ctx.config.service
    bundle = ctx.bundle(spec)
    with tempfile.TemporaryDirectory(dir=ctx.work) as tmp:
        results = worker_counts(
            bundle, spec.frames, list(ctx.config.worker_counts), ctx.config.service_jobs, Path(tmp)
        )
    sec.text(
        "`troupe serve` (embedded Redis, temporary data dir) and N `troupe worker` processes; "
        f"{ctx.config.service_jobs} capture jobs (default settings) of bundle `{spec.name}` "
        f"({spec.describe()}) queued together, then the workers started. Frames per minute over "
        "the window from the first job's start to the last job's end (server records; worker "
        "start-up outside it); wall: from starting the workers to the last job done. The "
        f"machine has {ctx.machine.cores} cores."
    )
    base = results[0].frames_per_minute if results else float("nan")
    sec.table(
        "Throughput of jobs queued together, by worker count",
        ("workers", "jobs", "frames", "window s", "wall s", "frames per minute", "speed-up"),
        [
            (r.workers, r.jobs, r.frames, _f(r.window_s, 1), _f(r.wall_s, 1),
             _f(r.frames_per_minute, 1), _f(r.frames_per_minute / base))
            for r in results
        ],
    )  # fmt: skip
    path, rel = ctx.plot_path("workers_throughput.png")
    plots.bars(
        path,
        [str(r.workers) for r in results],
        {"frames per minute": [r.frames_per_minute for r in results]},
        "frames per minute",
        "Service throughput against worker processes",
    )
    sec.plot(rel, "frames per minute against worker processes")
    sec.data = {"results": [r.to_dict() for r in results]}
    return sec


# ---------------------------------------------------------------------- learned
#: Seconds per frame of the learned stage for 2 persons x 8 cameras (the target it is judged on).
LEARNED_TARGET_S = 0.6


def learned(ctx: Context) -> Section:
    sec = ctx.section("learned", "The learned-evidence stage (BlazePose via LiteRT)")
    with tempfile.TemporaryDirectory(dir=ctx.work) as tmp:
        res = run_script("bench_learned.py", list(ctx.config.learned_args), Path(tmp) / "l.json")
    rows = res.data["rows"]
    sec.text(
        "Pose2Sim Demo_MultiPerson (tests/data), its 4 real 1088 x 1920 views each used twice: "
        f"{res.data['cameras']} cameras x 2 performers, a pool of {res.data['workers']} threads. "
        "`detect`: frame 0, the tiled detector in every view and the landmark model in every "
        "detection's ROI; `track`: the later frames, ROIs from the previous landmarks, the "
        "landmark model per person per view (the steady state while tracking). Every mask is "
        f"pasted into the full image. Target: track <= {LEARNED_TARGET_S} s per frame."
    )
    sec.table(
        "Seconds per frame of the learned stage",
        ("row", "persons found", "frames", "wall s/frame (median)", "CPU s/frame", "target"),
        [
            (name, r["persons"], r["frames"], _f(r["s_per_frame"], 3),
             _f(r["cpu_s_per_frame"], 3),
             f"<= {LEARNED_TARGET_S}: {'met' if r['s_per_frame'] <= LEARNED_TARGET_S else 'not met'}"
             if name == "track" else "")
            for name, r in rows.items()
        ],
        command=res.command,
    )  # fmt: skip
    sec.data = res.data
    return sec


#: Section key -> function, in report order.
SECTIONS: dict[str, Callable[[Context], Section]] = {
    "ablation": ablation,
    "samples": samples,
    "appearance": appearance,
    "segmentation": segmentation,
    "profiles": profiles,
    "stages": stages,
    "scaling": scaling,
    "workers": workers,
    "learned": learned,
}


def cpu_seconds() -> float:
    """CPU seconds of this process and all its descendants (all threads), user + system."""
    return tree_cpu_s()


def run_section(ctx: Context, key: str) -> tuple[Section, float, float]:
    """Run one section; (section with its wall seconds, synthesis seconds within it, CPU
    seconds: on a busy machine wall seconds overstate what a quiet one takes)."""
    t0, synth0, cpu0 = time.perf_counter(), ctx.synth_s, cpu_seconds()
    sec = SECTIONS[key](ctx)
    sec.seconds = time.perf_counter() - t0
    return sec, ctx.synth_s - synth0, cpu_seconds() - cpu0
