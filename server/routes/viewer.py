"""``/viewer/{job_id}``: the web viewer page and its static files (no API key here).

The page itself holds no data: it reads the API key from the URL fragment (``#key=...``;
fragments never reach the server or its logs), and sends it as the ``X-API-Key`` header on its calls to ``/v1/jobs/{id}`` and
``/v1/jobs/{id}/results/{name}``. Files served:

    /viewer/{job_id}             client/viewer/index.html
    /viewer/app/{path}           client/viewer/src/*.js, client/viewer/styles/*.css
    /viewer/three/{path}         three.js module build and addons from client/viewer/node_modules
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse

router = APIRouter(prefix="/viewer", tags=["viewer"])

VIEWER_DIR = Path(__file__).resolve().parents[2] / "client" / "viewer"
"""The viewer's sources (index.html, src/, styles/)."""
THREE_DIR = VIEWER_DIR / "node_modules" / "three"
"""three.js as installed by npm (``make setup``: npm ci in client/viewer)."""
APP_FOLDERS = ("src", "styles")
THREE_FOLDERS = ("build", "examples/jsm")
FILE_NOT_FOUND = "File not found"
MEDIA_TYPES = {".js": "text/javascript", ".css": "text/css", ".html": "text/html"}


def _serve(root: Path, folders: tuple[str, ...], name: str) -> FileResponse:
    """``root/name`` if it lies inside one of ``folders`` of ``root`` and is a file, else 404."""
    if "\x00" in name:
        raise HTTPException(404, detail=FILE_NOT_FOUND)
    path = (root / name).resolve()
    allowed = any(path.is_relative_to((root / f).resolve()) for f in folders)
    if not allowed or not path.is_file():
        raise HTTPException(404, detail=FILE_NOT_FOUND)
    return FileResponse(path, media_type=MEDIA_TYPES.get(path.suffix, "application/octet-stream"))


@router.get("/app/{name:path}", response_class=FileResponse, include_in_schema=False)
def viewer_asset(name: str) -> FileResponse:
    """The viewer's own scripts and styles."""
    return _serve(VIEWER_DIR, APP_FOLDERS, name)


@router.get("/three/{name:path}", response_class=FileResponse, include_in_schema=False)
def three_module(name: str) -> FileResponse:
    """three.js ES modules (import map in index.html), straight from node_modules."""
    return _serve(THREE_DIR, THREE_FOLDERS, name)


@router.get("/{job_id}", response_class=FileResponse, include_in_schema=False)
def viewer_page(job_id: str) -> FileResponse:
    """The viewer page for job ``job_id`` (the page fetches the job with the key it is given)."""
    return FileResponse(VIEWER_DIR / "index.html", media_type="text/html")
