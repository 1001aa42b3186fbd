"""``highwayllm serve``: run the planning service with uvicorn.

Settings come from the ``HIGHWAYLLM_*`` environment (``service.settings``); ``--host``
and ``--port`` override ``HIGHWAYLLM_HOST`` / ``HIGHWAYLLM_PORT``. Settings and
artefacts are checked before uvicorn starts, so a bad value or a missing knowledge
base is one line naming the variable, the path and the command that builds it.

``--workers N`` (N > 1) runs N uvicorn worker processes on one socket, under uvicorn's
own supervisor (it restarts a worker that dies). Each worker loads the policy, the
knowledge base and the LLM once (``worker_app``); they share nothing but Redis, and
``/metrics`` adds up every worker's series (Prometheus multiprocess mode).
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fastapi import FastAPI

    from service.protocol import ConnectionLimits
    from service.settings import Settings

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
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="uvicorn worker processes, each with its own policy, knowledge base and LLM "
                        "(default: %(default)s)")
    p.set_defaults(handler=run)


def connection_limits(settings: Settings) -> ConnectionLimits:
    from service.protocol import ConnectionLimits

    return ConnectionLimits(max_header_bytes=settings.max_header_bytes, max_headers=settings.max_headers,
                            header_timeout_s=settings.header_timeout_s, body_timeout_s=settings.body_timeout_s,
                            idle_timeout_s=settings.idle_timeout_s)


def worker_app() -> FastAPI:
    """The app of one worker of ``serve --workers N`` (uvicorn's factory; settings from the
    environment the supervisor passed on)."""
    from service.app import build_services, create_app
    from service.metrics import Metrics
    from service.settings import load_settings

    # A spawned worker starts with logging unconfigured (the CLI configured only the supervisor):
    # without this its INFO lines (Redis lost / back, LLM errors) would vanish.
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("faiss.loader").setLevel(logging.WARNING)
    logging.getLogger("httpx").setLevel(logging.WARNING)
    settings = load_settings()
    return create_app(settings, services=build_services(settings, Metrics()))


def _load_parts() -> None:
    """Load and release every part, as a worker will (raises what ``build_services`` raises)."""
    from service.app import build_services
    from service.metrics import Metrics
    from service.settings import load_settings

    build_services(load_settings(), Metrics()).close()


def __getattr__(name: str) -> object:
    # uvicorn imports a worker's protocol class by name ("service.serve:WorkerProtocol"): a class
    # made from the settings, since the supervisor cannot pickle the one it would make itself.
    if name == "WorkerProtocol":
        from service.protocol import guarded_protocol
        from service.settings import load_settings

        return guarded_protocol(connection_limits(load_settings()))
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def run(args: argparse.Namespace) -> int:
    for name in _THREAD_ENV:
        os.environ.setdefault(name, "1")
    # No *_created series: they double the /metrics text and nobody graphs them (read at import).
    os.environ.setdefault("PROMETHEUS_DISABLE_CREATED_SERIES", "True")
    import uvicorn

    logging.getLogger("faiss.loader").setLevel(logging.WARNING)  # its CPU-feature probing is noise here

    from service.app import build_services, create_app
    from service.metrics import Metrics
    from service.protocol import guarded_protocol
    from service.settings import load_settings

    overrides: dict[str, object] = {}
    if args.host is not None:
        overrides["host"] = args.host
    if args.port is not None:
        if not 1 <= args.port <= 65535:
            raise ValueError(f"--port must be in 1..65535, got {args.port}")
        overrides["port"] = args.port
    if args.workers < 1:
        raise ValueError(f"--workers must be at least 1, got {args.workers}")
    settings = load_settings(**overrides)  # ValueError naming the variable
    settings.check_artifacts()  # FileNotFoundError naming the path and the build command
    if args.workers > 1:
        return _run_workers(args, settings)
    # Load the parts here, not in uvicorn's lifespan, so that a bad artefact is one line (ValueError).
    services = build_services(settings, Metrics())
    app = create_app(settings, services=services)
    # uvicorn's own protocol bounds neither the head nor slow clients (service.protocol).
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=args.log_level,
                access_log=not args.no_access_log, workers=1, lifespan="on",
                http=guarded_protocol(connection_limits(settings)),
                timeout_keep_alive=settings.idle_timeout_s)  # type: ignore[arg-type]  # a float works
    return 0


def _run_workers(args: argparse.Namespace, settings: Settings) -> int:
    """``args.workers`` uvicorn workers; each loads its parts in ``worker_app``."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    import uvicorn

    # The workers read the same settings, including the --host / --port overrides.
    os.environ["HIGHWAYLLM_HOST"], os.environ["HIGHWAYLLM_PORT"] = settings.host, str(settings.port)
    # A bad artefact (an unreadable KB, a broken model) is one line here, not N workers failing and
    # being restarted for ever; loaded in a throw-away process so the supervisor stays small.
    given = os.environ.pop("PROMETHEUS_MULTIPROC_DIR", None)  # the operator's folder, kept; else a temporary one
    with ProcessPoolExecutor(1, mp_context=get_context("spawn")) as pool:  # (it writes no metrics there)
        pool.submit(_load_parts).result()
    with tempfile.TemporaryDirectory(prefix="highwayllm-metrics-") as metrics_dir:
        os.environ["PROMETHEUS_MULTIPROC_DIR"] = given or metrics_dir  # /metrics sums the workers' series
        uvicorn.run("service.serve:worker_app", factory=True, host=settings.host, port=settings.port,
                    workers=args.workers, log_level=args.log_level, access_log=not args.no_access_log,
                    lifespan="on", http="service.serve:WorkerProtocol",
                    timeout_keep_alive=settings.idle_timeout_s)  # type: ignore[arg-type]  # a float works
    return 0
