"""A cap on the size of request bodies that are not file uploads (the JSON of ``POST
/v1/jobs`` and any body sent to another route), as ASGI middleware.

The uploads (``POST`` of calibrations, sequences, templates) stream their bodies to disk
under their own limits (``server.uploads``) and pass through untouched. Every other request
is refused with 413 when its ``Content-Length`` says it is larger than the cap, or when its
body grows past the cap while it is read (chunked transfer); a body within the cap is read
whole here (at most the cap, bytes) and handed on to the app.
"""

from __future__ import annotations

from collections.abc import Iterable

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from api.errors import REQUEST_TOO_LARGE, ErrorDetail


class BodyLimit:
    """ASGI middleware: 413 (``ErrorDetail``, REQUEST_TOO_LARGE) for a request body over
    ``max_bytes`` bytes, except ``POST`` to one of ``upload_paths``."""

    def __init__(self, app: ASGIApp, max_bytes: int, upload_paths: Iterable[str]) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.upload_paths = frozenset(upload_paths)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or (
            scope["method"] == "POST" and scope["path"].rstrip("/") in self.upload_paths
        ):
            await self.app(scope, receive, send)
            return
        declared = _content_length(scope)
        if declared is not None and declared > self.max_bytes:
            problem = f"Content-Length {declared} exceeds the limit of {self.max_bytes} bytes"
            await _too_large(send, problem)
            return
        messages: list[Message] = []
        total = 0
        while True:
            message = await receive()
            messages.append(message)
            if message["type"] != "http.request":
                break  # http.disconnect: the app sees it too
            total += len(message.get("body", b""))
            if total > self.max_bytes:
                await _too_large(send, f"body exceeds the limit of {self.max_bytes} bytes")
                return
            if not message.get("more_body", False):
                break
        replay = iter(messages)

        async def replayed() -> Message:
            for message in replay:
                return message
            return await receive()

        await self.app(scope, replayed, send)


def _content_length(scope: Scope) -> int | None:
    for name, value in scope.get("headers", []):
        if name == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None
    return None


async def _too_large(send: Send, problem: str) -> None:
    body = ErrorDetail(detail=REQUEST_TOO_LARGE, problems=[problem]).model_dump_json().encode()
    await send(
        {
            "type": "http.response.start",
            "status": 413,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})
