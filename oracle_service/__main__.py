"""``python -m oracle_service --host 127.0.0.1 --port 8000``: run the oracle under uvicorn.

Everything else is configured by environment variables (see README "Settings").
"""

from __future__ import annotations

import argparse
import logging
import sys

KEEP_ALIVE_SECONDS = 5  # [s] an idle connection between requests is closed after this (uvicorn's)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m oracle_service", description=__doc__)
    parser.add_argument(
        "--host", default="127.0.0.1", help="interface to bind (default %(default)s)"
    )
    parser.add_argument("--port", type=int, default=8000, help="TCP port (default %(default)s)")
    parser.add_argument(
        "--access-log", action="store_true", help="log every request (off by default: it costs)"
    )
    parser.add_argument("--log-level", default=None, help="overrides ORACLE_LOG_LEVEL")
    args = parser.parse_args(argv)

    import uvicorn
    from pydantic import ValidationError

    from oracle_service.http.app import create_app
    from oracle_service.http.serving import (
        DESCRIPTORS_KEPT,
        ConnectionLimits,
        fit_descriptors,
        uvicorn_options,
    )
    from oracle_service.settings import get_settings

    try:
        settings = get_settings()
    except ValidationError as exc:
        print(f"invalid settings:\n{exc}", file=sys.stderr)
        return 2
    level = (args.log_level or settings.log_level).upper()
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    # Descriptors beside the client connections: LLM calls and label items in flight, and with
    # a store one Redis connection per request in progress.
    kept = DESCRIPTORS_KEPT + settings.llm_concurrency + settings.label_concurrency
    if settings.store is not None:
        kept += settings.max_connections
    limits = ConnectionLimits(
        header_timeout=settings.header_timeout,
        max_header_bytes=settings.max_header_bytes,
        max_connections=fit_descriptors(settings.max_connections, kept),
    )
    uvicorn.run(
        create_app(settings),
        host=args.host,
        port=args.port,
        log_level=level.lower(),
        access_log=args.access_log,
        timeout_keep_alive=KEEP_ALIVE_SECONDS,
        **uvicorn_options(limits),
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
