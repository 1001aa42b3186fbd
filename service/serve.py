"""``highwayllm serve``: run the planning service with uvicorn (one worker process).

Settings come from the ``HIGHWAYLLM_*`` environment (``service.settings``); ``--host``
and ``--port`` override ``HIGHWAYLLM_HOST`` / ``HIGHWAYLLM_PORT``. Settings and
artefacts are checked before uvicorn starts, so a bad value or a missing knowledge
base is one line naming the variable, the path and the command that builds it.
"""

from __future__ import annotations

import argparse
import os

#: Thread caps for BLAS / OpenMP, set before numpy, torch or FAISS are imported.
_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "serve", help="run the planning service (uvicorn)",
        description="Serve the HighwayLLM planning API. Configure it with HIGHWAYLLM_* environment variables "
                    "(e.g. HIGHWAYLLM_KB_DIR, HIGHWAYLLM_REDIS_URL, HIGHWAYLLM_LLM_BACKEND, HIGHWAYLLM_API_KEY).")
    p.add_argument("--host", default=None, help="address to bind (default: HIGHWAYLLM_HOST or 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="port to bind (default: HIGHWAYLLM_PORT or 8000)")
    p.add_argument("--log-level", default="info", choices=("critical", "error", "warning", "info", "debug"),
                   help="uvicorn log level")
    p.add_argument("--no-access-log", action="store_true", help="do not log every request (faster)")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    for name in _THREAD_ENV:
        os.environ.setdefault(name, "1")
    # No *_created series: they double the /metrics text and nobody graphs them (read at import).
    os.environ.setdefault("PROMETHEUS_DISABLE_CREATED_SERIES", "True")
    import logging

    import uvicorn

    logging.getLogger("faiss.loader").setLevel(logging.WARNING)  # its CPU-feature probing is noise here

    from service.app import build_services, create_app
    from service.metrics import Metrics
    from service.protocol import ConnectionLimits, guarded_protocol
    from service.settings import load_settings

    overrides: dict[str, object] = {}
    if args.host is not None:
        overrides["host"] = args.host
    if args.port is not None:
        if not 1 <= args.port <= 65535:
            raise ValueError(f"--port must be in 1..65535, got {args.port}")
        overrides["port"] = args.port
    settings = load_settings(**overrides)  # ValueError naming the variable
    settings.check_artifacts()  # FileNotFoundError naming the path and the build command
    # Load the parts here, not in uvicorn's lifespan, so that a bad artefact is one line (ValueError).
    services = build_services(settings, Metrics())
    app = create_app(settings, services=services)
    limits = ConnectionLimits(max_header_bytes=settings.max_header_bytes, max_headers=settings.max_headers,
                              header_timeout_s=settings.header_timeout_s, body_timeout_s=settings.body_timeout_s,
                              idle_timeout_s=settings.idle_timeout_s)
    # uvicorn's own protocol bounds neither the head nor slow clients (service.protocol).
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=args.log_level,
                access_log=not args.no_access_log, workers=1, lifespan="on", http=guarded_protocol(limits),
                timeout_keep_alive=settings.idle_timeout_s)  # type: ignore[arg-type]  # a float works
    return 0
