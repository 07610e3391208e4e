"""``troupe`` commands of the capture service: serve, worker, keys, upload, submit, status,
download. ``register(app)`` adds them to the main Typer app (worker/cli/main.py).

Client commands read ``--url`` / TROUPE_URL and ``--api-key`` / TROUPE_API_KEY; they import
only ``client.client`` and ``api``. ``serve``, ``worker`` and ``keys`` run on the service
machine and import ``server`` / ``worker`` inside the command.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated

import typer
from pydantic import ValidationError

from api.sequences import SizeMismatch
from client.client import DEFAULT_URL, Timeouts, TroupeClient, TroupeError

UrlOpt = Annotated[str, typer.Option("--url", envvar="TROUPE_URL", help="Server URL.")]
KeyOpt = Annotated[str | None, typer.Option("--api-key", envvar="TROUPE_API_KEY", help="API key.")]
SizeMismatchOpt = Annotated[
    SizeMismatch,
    typer.Option(
        help="Frames whose size differs from the calibration: 'error' refuses them, 'crop' "
        "crops frames a few pixels (at most 16) larger to the calibrated size (right and "
        "bottom edges)."
    ),
]
DataDirOpt = Annotated[
    Path | None,
    typer.Option("--data-dir", help="Data store folder (default TROUPE_DATA_DIR or ./data)."),
]

keys_app = typer.Typer(help="Create, list and revoke API keys (run on the service machine).",
                       no_args_is_help=True)  # fmt: skip


def _fail(message: str, code: int = 2) -> None:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code=code)


def _client(url: str, api_key: str | None) -> TroupeClient:
    return TroupeClient(url, api_key)


def _keys_file(data_dir: Path | None) -> Path:
    from server.settings import Settings
    from worker.jobs.layout import DataLayout

    settings = Settings() if data_dir is None else Settings(data_dir=data_dir)
    return DataLayout(settings.data_dir).keys_file


# ---------------------------------------------------------------------- service side
def serve(
    host: Annotated[str | None, typer.Option(help="Bind address (TROUPE_HOST).")] = None,
    port: Annotated[int | None, typer.Option(help="Port (TROUPE_PORT).")] = None,
    data_dir: DataDirOpt = None,
    workers: Annotated[int, typer.Option(min=0, help="Queue workers to start beside it.")] = 0,
) -> None:
    """Run the HTTP API (uvicorn). Without TROUPE_REDIS_URL an embedded Redis (AOF on) is
    started in the data dir."""
    from server.serve import serve as run_server
    from server.settings import Settings

    settings = Settings()
    overrides = {"host": host, "port": port, "data_dir": data_dir}
    settings = settings.model_copy(update={k: v for k, v in overrides.items() if v is not None})
    run_server(settings, workers=workers)


def worker(
    data_dir: DataDirOpt = None,
    burst: Annotated[bool, typer.Option(help="Quit when the queue is empty.")] = False,
) -> None:
    """Run one queue worker (RQ, JSON payloads). Start more for more throughput; SIGTERM
    finishes the current frame and hands the job back."""
    from worker.jobs.settings import WorkerSettings
    from worker.queue.worker_main import run_worker

    settings = WorkerSettings() if data_dir is None else WorkerSettings(data_dir=data_dir)
    run_worker(settings, burst=burst)


@keys_app.command("create")
def keys_create(
    label: Annotated[str, typer.Option(help="A note to tell keys apart.")] = "",
    data_dir: DataDirOpt = None,
) -> None:
    """Make a new API key and print it (once: only its hash is stored)."""
    from server.auth import create_key

    record, key = create_key(_keys_file(data_dir), label)
    typer.echo(key)
    typer.echo(f"key id {record.id} (the key is shown only now; store it)", err=True)


@keys_app.command("list")
def keys_list(data_dir: DataDirOpt = None) -> None:
    """List key ids, labels and creation times (never the keys)."""
    from server.auth import list_keys

    for record in list_keys(_keys_file(data_dir)):
        typer.echo(f"{record.id}  {record.created_at}  {record.label}")


@keys_app.command("revoke")
def keys_revoke(
    key_id: Annotated[str, typer.Argument(help="Key id (from `troupe keys list`).")],
    data_dir: DataDirOpt = None,
) -> None:
    """Revoke a key; requests with it answer 401 from then on."""
    from server.auth import revoke_key

    if not revoke_key(_keys_file(data_dir), key_id):
        _fail(f"no key with id {key_id}")
    typer.echo(f"revoked {key_id}")


# ---------------------------------------------------------------------- client side
def upload(
    paths: Annotated[
        list[Path],
        typer.Argument(
            help="Bundle folder or .zip; a folder of per-camera videos (<cam>.mp4) or images "
            "(<cam>/<frame>.png); several such files (sent as bare files); or, with "
            "--calibration, a calibration file."
        ),
    ],
    calibration: Annotated[
        bool, typer.Option("--calibration", help="PATH is a calibration, not a bundle.")
    ] = False,
    calibration_id: Annotated[
        str | None, typer.Option(help="Validate the bundle against this calibration.")
    ] = None,
    name: Annotated[str | None, typer.Option(help="Name of the sequence.")] = None,
    size_mismatch: SizeMismatchOpt = "error",
    upload_timeout: Annotated[
        float | None,
        typer.Option(
            envvar="TROUPE_UPLOAD_TIMEOUT_S",
            min=1.0,
            help="Seconds to wait for the server's answer once the upload is sent (it "
            "validates first); default 60 s plus 30 s per GiB.",
        ),
    ] = None,
    url: UrlOpt = DEFAULT_URL,
    api_key: KeyOpt = None,
) -> None:
    """Upload a sequence (or, with --calibration, a calibration); prints its id. A bundle
    folder is zipped on the fly; other folders and lists of files go as bare files."""
    from rich.console import Console
    from rich.progress import BarColumn, DownloadColumn, Progress, TransferSpeedColumn

    for path in paths:
        if not path.exists():
            _fail(f"{path}: no such file or folder")
    if len(paths) > 1 and any(p.is_dir() for p in paths):
        _fail("give one folder, or several files")
    timeouts = Timeouts(upload_read=upload_timeout)
    try:
        with TroupeClient(url, api_key, timeouts=timeouts) as client:
            if calibration:
                if len(paths) != 1:
                    _fail("--calibration takes one file or folder")
                cal = client.upload_calibration(paths[0])
                typer.echo(cal.id)
                return
            with Progress(
                "[progress.description]{task.description}", BarColumn(), DownloadColumn(),
                TransferSpeedColumn(), transient=True, console=Console(stderr=True),
            ) as bar:  # fmt: skip
                task = bar.add_task("upload", total=None)
                seq = client.upload_sequence(
                    paths[0] if len(paths) == 1 else list(paths),
                    name=name,
                    calibration_id=calibration_id,
                    size_mismatch=size_mismatch,
                    on_bytes=lambda n: bar.advance(task, n),
                )
    except TroupeError as exc:
        _fail(str(exc))
    for warning in seq.warnings:
        typer.echo(f"warning: {warning}", err=True)
    typer.echo(seq.id)
    typer.echo(f"{len(seq.cameras)} cameras, {seq.n_frames} frames", err=True)


def submit(
    sequence_id: Annotated[str, typer.Argument(help="Sequence id (from `troupe upload`).")],
    calibration_id: Annotated[str | None, typer.Option(help="Calibration id.")] = None,
    person: Annotated[
        list[str] | None, typer.Option(help="Template id or 'auto', once per person.")
    ] = None,
    persons: Annotated[
        str | None,
        typer.Option(
            help="'auto': find and count the persons in frame 0; N: N persons, each 'auto' "
            "(instead of --person)."
        ),
    ] = None,
    option: Annotated[
        list[str] | None, typer.Option(help="Pipeline option KEY=VALUE (VALUE as JSON).")
    ] = None,
    url: UrlOpt = DEFAULT_URL,
    api_key: KeyOpt = None,
) -> None:
    """Create a job; prints its id."""
    request: list[str] | str | int | None = person
    if persons is not None:
        if person:
            _fail("--persons and --person: give one of them")
        if persons != "auto" and not persons.isdigit():
            _fail(f"--persons {persons!r}: expected 'auto' or a count")
        request = persons if persons == "auto" else int(persons)
    options = {}
    for item in option or []:
        key, sep, value = item.partition("=")
        if not sep:
            _fail(f"--option {item!r}: expected KEY=VALUE")
        try:
            options[key] = json.loads(value)
        except json.JSONDecodeError:
            options[key] = value
    try:
        with _client(url, api_key) as client:
            job = client.submit(
                sequence_id, calibration_id=calibration_id, persons=request, options=options
            )
    except (TroupeError, ValidationError) as exc:
        _fail(str(exc))
    typer.echo(job.id)


def _describe(job) -> str:
    p = job.progress
    if p is None:
        return job.state.value
    eta = f", ETA {p.eta_s:.0f} s" if p.eta_s is not None and not job.state.finished else ""
    return f"{job.state.value}: {p.stage} frame {p.frame}/{p.n_frames}{eta}"


def status(
    job_id: Annotated[str | None, typer.Argument(help="Job id; omitted: list jobs.")] = None,
    watch: Annotated[bool, typer.Option(help="Follow the job with a progress bar.")] = False,
    poll: Annotated[float, typer.Option(min=0.05, help="Seconds between polls.")] = 0.5,
    url: UrlOpt = DEFAULT_URL,
    api_key: KeyOpt = None,
) -> None:
    """Show a job (or all jobs). --watch draws stage, frames and ETA until it finishes;
    the exit code is 0 for succeeded, 1 otherwise."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    try:
        with _client(url, api_key) as client:
            if job_id is None:
                for job in client.jobs().data:
                    typer.echo(f"{job.id}  {_describe(job)}")
                return
            if not watch:
                job = client.job(job_id)
                typer.echo(_describe(job))
                if job.error:
                    typer.echo(f"error: {job.error}")
                return
            with Progress(
                TextColumn("{task.fields[stage]}"), BarColumn(), MofNCompleteColumn(),
                TextColumn("frames  ETA {task.fields[eta]}"), console=Console(stderr=True),
            ) as bar:  # fmt: skip
                task = bar.add_task("job", total=None, stage="queued", eta="?")

                def update(job) -> None:
                    p = job.progress
                    eta = "?" if p is None or p.eta_s is None else f"{p.eta_s:.0f} s"
                    stage = job.state.value if p is None else f"{job.state.value} {p.stage}"
                    if p is not None:
                        bar.update(task, total=p.n_frames, completed=p.frame, stage=stage, eta=eta)
                    else:
                        bar.update(task, stage=stage, eta=eta)

                job = client.wait(job_id, poll_s=poll, on_update=update)
    except TroupeError as exc:
        _fail(str(exc))
    typer.echo(_describe(job))
    if job.error:
        typer.echo(f"error: {job.error}")
    if job.state.value != "succeeded":
        raise typer.Exit(code=1)


def download(
    job_id: Annotated[str, typer.Argument(help="Job id.")],
    out: Annotated[Path, typer.Argument(help="Folder to write the results into.")],
    name: Annotated[
        list[str] | None, typer.Option(help="Only these result files (default all).")
    ] = None,
    url: UrlOpt = DEFAULT_URL,
    api_key: KeyOpt = None,
) -> None:
    """Download a job's results into OUT (relative names kept)."""
    started = time.monotonic()
    try:
        with _client(url, api_key) as client:
            out.mkdir(parents=True, exist_ok=True)
            if name:
                paths = [client.download(job_id, n, out) for n in name]
            else:
                paths = client.download_all(job_id, out)
    except TroupeError as exc:
        _fail(str(exc))
    typer.echo(f"{len(paths)} files into {out} in {time.monotonic() - started:.1f} s")


def register(app: typer.Typer) -> None:
    """Add the service commands to ``app`` (the ``troupe`` command line)."""
    app.command()(serve)
    app.command()(worker)
    app.add_typer(keys_app, name="keys")
    app.command()(upload)
    app.command()(submit)
    app.command()(status)
    app.command()(download)
