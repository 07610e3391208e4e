"""The `troupe` command line.

Commands that run the library in-process import it through ``worker.cli.library`` (the one
seam), inside the command function: ``troupe --help`` and the service commands stay light.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from worker.cli.service import SizeMismatchOpt

if TYPE_CHECKING:
    from worker.cli.library import BundleError

app = typer.Typer(
    name="troupe",
    help="Troupe: markerless motion capture of several people at once.",
    no_args_is_help=True,
    add_completion=False,
)
calib_app = typer.Typer(help="Read, check and convert camera calibrations.", no_args_is_help=True)
app.add_typer(calib_app, name="calib")


def _register_service_commands() -> None:
    from worker.cli.service import register

    register(app)


_register_service_commands()


def _fail(message: str) -> None:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code=2)


def _bundle_message(exc: BundleError) -> str:
    """A BundleError's problems, with the command line's way to crop (not the Python one)
    when cropping would have accepted the frames."""
    from worker.cli.library import MAX_CROP_PX

    if not exc.croppable:
        return str(exc)
    plain = type(exc)(exc.problems, exc.root)  # without the Python-argument hint
    return (
        f"{plain}\nhint: frames at most {MAX_CROP_PX} px larger than calibrated are cropped "
        "to the calibrated size with --size-mismatch crop"
    )


@app.command()
def version() -> None:
    """Print the software version."""
    from importlib.metadata import version as pkg_version

    typer.echo(pkg_version("troupe"))


@app.command()
def synth(
    out: Annotated[Path, typer.Argument(help="Folder to write the bundle into.")],
    persons: Annotated[int, typer.Option(min=1, max=4, help="Number of persons K.")] = 2,
    cameras: Annotated[int, typer.Option(min=4, max=12, help="Number of cameras C.")] = 8,
    frames: Annotated[int, typer.Option(min=1, help="Number of frames F.")] = 10,
    width: Annotated[int, typer.Option(min=16, help="Image width, pixels.")] = 1000,
    height: Annotated[int, typer.Option(min=16, help="Image height, pixels.")] = 1000,
    seed: Annotated[int, typer.Option(help="Random seed; same arguments give the same bytes.")] = 0,
    motion: Annotated[
        str,
        typer.Option(
            help="walk, dance, hug, push, wrestle, arms_crossing, salsa, crossing (1-3 persons); "
            "default: hug, or walk for one person"
        ),
    ] = "",
    fps: Annotated[float, typer.Option(min=1.0, help="Frame rate, frames per second.")] = 25.0,
    similar_tones: Annotated[
        bool, typer.Option(help="Clothes of similar colour for everyone.")
    ] = False,
    identical_clothes: Annotated[
        bool, typer.Option(help="Persons 1 and 2 wear the same clothes.")
    ] = False,
    sensor_noise: Annotated[
        float, typer.Option(min=0.0, help="Image noise std, grey levels.")
    ] = 0.0,
    silhouette_noise: Annotated[
        float, typer.Option(min=0.0, help="Mask noise: fraction of the boundary disturbed.")
    ] = 0.0,
    calib_jitter: Annotated[
        float, typer.Option(min=0.0, help="Calibration error written, pixels.")
    ] = 0.0,
    wobble: Annotated[
        float, typer.Option(min=0.0, help="Non-rigid surface wobble amplitude, metres.")
    ] = 0.0,
    rig: Annotated[
        str,
        typer.Option(
            help="human (Troupe's 39-DoF template), bvh (the salsa take's own 43-joint "
            "skeleton on a body built from its bones) or xbot (the Mixamo Xbot model's own "
            "67-joint rig, mesh and skin; needs Xbot.glb in the test data); bvh and xbot play "
            "motion salsa"
        ),
    ] = "human",
    distortion_k1: Annotated[
        float, typer.Option(help="Radial lens distortion k1 of every camera (OpenCV).")
    ] = 0.0,
) -> None:
    """Synthesise a multi-camera bundle with exact ground truth (layout: docs/ARCHITECTURE.md)."""
    from worker.cli.library import SynthOptions, synthesize

    if not motion:
        motion = "hug" if persons >= 2 else "walk"
    options = SynthOptions(
        persons=persons,
        cameras=cameras,
        frames=frames,
        width=width,
        height=height,
        seed=seed,
        motion=motion,
        fps=fps,
        similar_tones=similar_tones,
        identical_clothes=identical_clothes,
        sensor_noise=sensor_noise,
        silhouette_noise=silhouette_noise,
        calib_jitter_px=calib_jitter,
        wobble_m=wobble,
        rig=rig,
        distortion_k1=distortion_k1,
    )
    try:
        summary = synthesize(out, options, progress=True)
    except ValueError as exc:
        _fail(str(exc))
    typer.echo(summary)


@app.command()
def demo(
    out: Annotated[Path, typer.Option(help="Folder for the demo's outputs.")] = Path("out/demo"),
    exit_: Annotated[
        bool,
        typer.Option("--exit", help="Stop the service after the job (for scripts and tests)."),
    ] = False,
    frames: Annotated[int, typer.Option(min=2, help="Frames of the synthetic bundle.")] = 8,
    cameras: Annotated[int, typer.Option(min=2, help="Cameras of the synthetic bundle.")] = 8,
) -> None:
    """The whole service on this machine: synthesise a small two-person bundle, start the
    API with an embedded Redis and one worker, upload the bundle over HTTP, run the job,
    download the results, then serve the viewer until Ctrl-C."""
    from worker.cli.demo import run_demo

    run_demo(out, keep_serving=not exit_, frames=frames, cameras=cameras)


@app.command()
def track(
    bundle: Annotated[Path, typer.Argument(help="Bundle folder (templates posed at frame 0).")],
    out: Annotated[Path, typer.Option(help="Folder for tracks.json and surfaces.npz.")],
    persons: Annotated[
        list[str] | None,
        typer.Option(
            help="Persons to track (default: every template); 'auto' finds, sizes and poses "
            "the persons of frame 0, a number N does so for N persons."
        ),
    ] = None,
    frames: Annotated[
        int | None, typer.Option(min=1, help="Track only the first N frames.")
    ] = None,
    no_refinement: Annotated[
        bool, typer.Option(help="Skip surface refinement (Sec. 4.2).")
    ] = False,
    profile: Annotated[
        str,
        typer.Option(
            help="Settings profile: 'default', or 'paper' (the paper's parameters at full "
            "resolution, no speed shortcuts; worker/vision/tracking/profiles.py)."
        ),
    ] = "default",
    size_mismatch: SizeMismatchOpt = "error",
) -> None:
    """Track the persons of a bundle in-process (paper Algorithm 1 per person)."""
    import sys

    from worker.cli.library import (
        BundleError,
        InitialisationError,
        ProfileError,
        SurfaceRefinementSettings,
        TrackError,
        track_bundle,
    )
    from worker.cli.library import profile as settings_profile

    try:
        chosen = settings_profile(profile)
    except ProfileError as exc:
        _fail(str(exc))
    settings = chosen.tracking
    if no_refinement:
        settings = settings.model_copy(
            update={"refinement": SurfaceRefinementSettings(enabled=False)}
        )
    bar = None
    if sys.stderr.isatty():
        from rich.progress import Progress

        bar = Progress()
        bar.start()
        task = bar.add_task("tracking", total=None)

    def on_frame(p) -> None:
        if bar is not None:
            bar.update(task, total=p.n_frames, completed=p.frame + 1)

    try:
        doc = track_bundle(
            bundle,
            out,
            persons=persons,
            settings=settings,
            frames=frames,
            on_frame=on_frame,
            segmentation=chosen.segmentation,
            size_mismatch=size_mismatch,
        )
    except BundleError as exc:
        _fail(_bundle_message(exc))
    except (TrackError, InitialisationError, ValueError) as exc:
        _fail(str(exc))
    finally:
        if bar is not None:
            bar.stop()
    typer.echo(
        f"wrote {out / 'tracks.json'} ({len(doc.frames)} frames, persons {', '.join(doc.persons)})"
    )


@app.command("eval")
def evaluate(
    bundle: Annotated[Path, typer.Argument(help="Synthetic bundle with ground_truth/.")],
    tracks_dir: Annotated[Path, typer.Argument(help="Folder holding tracks.json.")],
    match: Annotated[
        str,
        typer.Option(
            help="Pair tracked and true persons by 'id' (p1 = p1) or by position at the "
            "first frame, 'nearest' (for persons found with --persons auto)."
        ),
    ] = "id",
) -> None:
    """Compare tracks with ground truth; write report.json and PNG plots next to tracks.json.

    report.json: joint and vertex errors (overall and per person), lost frames, and from the
    tracker's label maps (DIR/labels/) the labelling accuracy over foreground pixels (overall
    and per camera, paper Sec. 6.2.2) and the identity swaps (worker/vision/tracking/evaluate.py)."""
    from worker.cli.library import EvaluationError
    from worker.cli.library import evaluate as run_eval

    try:
        report = run_eval(bundle, tracks_dir, match=match)
    except EvaluationError as exc:
        _fail(str(exc))
    j = report["joint_error_mm"]
    typer.echo(
        f"joint error mm: mean {j['mean']:.1f}  std {j['std']:.1f}  p95 {j['p95']:.1f}  max {j['max']:.1f}"
        f"  lost frames {len(report['lost_frames'])} of {report['frames']}"
    )
    if report["vertex_error_mm"]:
        typer.echo(f"vertex error mm: mean {report['vertex_error_mm']['mean']:.1f}")
    for pid, p in report["persons"].items():
        typer.echo(f"  {pid}: joint error mm mean {p['joint_error_mm']['mean']:.1f}")
    acc = report.get("label_accuracy")
    if acc:
        worst = acc["worst_camera"]
        typer.echo(
            f"label accuracy: {100 * acc['overall']:.2f} % overall, "
            f"{100 * acc['mean_camera']:.2f} % camera mean"
            + (f", worst {worst['camera']} {100 * worst['accuracy']:.2f} %" if worst else "")
        )
        swaps = report["identity_swaps"]
        typer.echo(
            f"identity swaps: {swaps['count']} views in {len(swaps['frames'])} frames"
            + (f" (frames {swaps['frames'][:10]})" if swaps["frames"] else "")
        )
    else:
        typer.echo("label accuracy: no labels/ next to tracks.json")
    typer.echo(f"wrote {tracks_dir / 'report.json'}")


@app.command()
def bench(
    what: Annotated[str, typer.Argument(help="render or synth")] = "render",
) -> None:
    """Print benchmark tables (speed only; nothing is asserted)."""
    import runpy

    scripts = {"render": "bench_render.py", "synth": "bench_synth.py"}
    if what not in scripts:
        _fail(f"unknown benchmark {what!r}; choose one of {sorted(scripts)}")
    path = Path(__file__).resolve().parents[1] / "benchmarks" / scripts[what]
    if not path.exists():
        _fail(f"benchmark script {path} not found")
    runpy.run_path(str(path), run_name="__main__")


@calib_app.command("show")
def calib_show(
    path: Annotated[
        Path, typer.Argument(help="calibration.json, intri/extri.yml folder, .toml or .qca.txt")
    ],
) -> None:
    """Read a calibration, validate it and print its cameras."""
    from worker.cli.library import CalibrationError, read_calibration

    try:
        cal = read_calibration(path)
    except (CalibrationError, OSError) as exc:
        _fail(str(exc))
    for cam in cal.cameras:
        c = cam.center
        typer.echo(
            f"{cam.name:>10}  {cam.width}x{cam.height}  f=({cam.K[0, 0]:.1f}, {cam.K[1, 1]:.1f}) px"
            f"  centre=({c[0]:+.3f}, {c[1]:+.3f}, {c[2]:+.3f}) m"
        )
    if cal.skipped:
        typer.echo(f"skipped (intrinsics or extrinsics only): {', '.join(cal.skipped)}")
    for warning in cal.warnings:
        typer.echo(f"warning: {warning}")


@calib_app.command("convert")
def calib_convert(
    src: Annotated[Path, typer.Argument(help="Calibration to read (any supported format).")],
    dst: Annotated[
        Path, typer.Argument(help="Output: .json, .toml, or a folder for EasyMocap yml.")
    ],
) -> None:
    """Convert a calibration between formats (ours, EasyMocap, anipose/Pose2Sim TOML)."""
    from worker.cli.library import (
        CalibrationError,
        read_calibration,
        write_calibration_json,
        write_easymocap,
        write_toml,
    )

    try:
        cal = read_calibration(src)
    except (CalibrationError, OSError) as exc:
        _fail(str(exc))
    if dst.suffix == ".json":
        write_calibration_json(cal, dst)
    elif dst.suffix == ".toml":
        write_toml(cal, dst)
    else:
        write_easymocap(cal, dst)
    typer.echo(f"wrote {dst} ({len(cal.cameras)} cameras)")


if __name__ == "__main__":
    app()
