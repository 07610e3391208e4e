"""Response headers every answer carries, and the access log without API keys.

Every response gets ``X-Content-Type-Options: nosniff``, ``Referrer-Policy: no-referrer``
and a ``Content-Security-Policy``: the viewer's pages may load scripts, styles and images
from this server only (plus its one inline import map, by hash, and the ``blob:`` / ``data:``
images and buffers it makes from downloaded results); the interactive API docs may load
FastAPI's Swagger UI / ReDoc assets from their CDN; everything else (JSON, result files)
may load nothing.

The viewer takes the API key from the URL fragment only, which never reaches the server;
:class:`RedactKeys` still masks ``key=`` / ``api_key=`` query values in uvicorn's access
log, for addresses written by hand.
"""

from __future__ import annotations

import base64
import hashlib
import logging
import re
from pathlib import Path

from starlette.types import ASGIApp, Message, Receive, Scope, Send

VIEWER_INDEX = Path(__file__).resolve().parents[1] / "client" / "viewer" / "index.html"
"""The viewer page, whose inline import map the viewer's policy allows by its hash."""

_INLINE_SCRIPT = re.compile(r"<script type=\"importmap\">(.*?)</script>", re.DOTALL)


def _inline_script_hashes(page: Path) -> list[str]:
    """CSP source expressions ('sha256-<base64>') of the page's inline import maps."""
    if not page.is_file():
        return []
    return [
        "'sha256-" + base64.b64encode(hashlib.sha256(m.encode()).digest()).decode() + "'"
        for m in _INLINE_SCRIPT.findall(page.read_text(encoding="utf-8"))
    ]


API_POLICY = "default-src 'none'; frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
"""Content-Security-Policy of API answers: a JSON body or a file loads nothing."""

VIEWER_POLICY = "; ".join(
    [
        "default-src 'self'",
        "script-src 'self' " + " ".join(_inline_script_hashes(VIEWER_INDEX)),
        "style-src 'self'",
        "img-src 'self' blob: data:",
        "connect-src 'self' blob: data:",
        "object-src 'none'",
        "base-uri 'none'",
        "form-action 'none'",
        "frame-ancestors 'none'",
    ]
)
"""Content-Security-Policy of the viewer's pages and assets."""

DOCS_CDN = "https://cdn.jsdelivr.net"
DOCS_POLICY = "; ".join(
    [
        "default-src 'self'",
        f"script-src 'self' 'unsafe-inline' {DOCS_CDN}",
        f"style-src 'self' 'unsafe-inline' {DOCS_CDN} https://fonts.googleapis.com",
        "font-src 'self' https://fonts.gstatic.com",
        "img-src 'self' data: https://fastapi.tiangolo.com",
        "worker-src 'self' blob:",
        "frame-ancestors 'none'",
    ]
)
"""Content-Security-Policy of /docs and /redoc (FastAPI's pages: inline set-up script and
assets from the CDN)."""

DOCS_PATHS = ("/docs", "/redoc")


def content_security_policy(path: str) -> str:
    """The policy for a response to ``path``."""
    if path == "/viewer" or path.startswith("/viewer/"):
        return VIEWER_POLICY
    if path in DOCS_PATHS or path.startswith("/docs/"):
        return DOCS_POLICY
    return API_POLICY


class SecurityHeaders:
    """ASGI middleware adding the headers of the module docstring to every response (those
    the app set itself are kept)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        extra = [
            (b"content-security-policy", content_security_policy(scope["path"]).encode()),
            (b"referrer-policy", b"no-referrer"),
            (b"x-content-type-options", b"nosniff"),
        ]

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                present = {name.lower() for name, _ in headers}
                headers += [(name, value) for name, value in extra if name not in present]
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_headers)


_KEY_IN_QUERY = re.compile(r"([?&](?:key|api_key|api-key)=)[^&#\s]*", re.IGNORECASE)

ACCESS_LOGGER = "uvicorn.access"


def redact_keys(target: str) -> str:
    """``target`` (path and query) with the values of key parameters written ``***``."""
    return _KEY_IN_QUERY.sub(r"\1***", target)


class RedactKeys(logging.Filter):
    """Masks key parameters in the request targets of uvicorn's access log records (the
    record's arguments: client, method, target, HTTP version, status)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(redact_keys(a) if isinstance(a, str) else a for a in record.args)
        return True


def install_access_log_redaction() -> None:
    """Add :class:`RedactKeys` to uvicorn's access logger (once per process)."""
    logger = logging.getLogger(ACCESS_LOGGER)
    if not any(isinstance(f, RedactKeys) for f in logger.filters):
        logger.addFilter(RedactKeys())
