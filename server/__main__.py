"""``python -m server [--host H] [--port P]``: the API under uvicorn (``troupe serve``)."""

from __future__ import annotations

import argparse

from server.serve import serve
from server.settings import Settings


def main() -> None:
    parser = argparse.ArgumentParser(description="Run the Troupe API server.")
    parser.add_argument("--host", default=None, help="bind address (TROUPE_HOST)")
    parser.add_argument("--port", type=int, default=None, help="port (TROUPE_PORT)")
    parser.add_argument("--workers", type=int, default=0, help="queue workers to start beside it")
    args = parser.parse_args()
    settings = Settings()
    overrides = {k: v for k, v in (("host", args.host), ("port", args.port)) if v is not None}
    try:
        serve(settings.model_copy(update=overrides), workers=args.workers)
    except KeyboardInterrupt:  # Ctrl-C / SIGINT: uvicorn has shut down cleanly by now
        pass


if __name__ == "__main__":
    main()
