"""The FastAPI app factory: ``create_app(settings)``.

Nothing is built at import time. ``create_app`` wires routes, error handlers and
middleware; its lifespan loads the parts once, in this order, failing fast with a
message that names what to fix: thread counts, the policy checkpoint, the knowledge
base, the LLM backend, the Redis cache client and the bounded worker pool.

Serve it with ``highwayllm serve`` or ``uvicorn --factory service.app:create_app``.
"""

from __future__ import annotations

import logging
import os
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from importlib import metadata

from fastapi import APIRouter, Depends, FastAPI
from fastapi.routing import APIRoute

from service.cache import RetrievalCache
from service.deps import Services, WorkerPool
from service.errors import install_error_handlers
from service.metrics import Metrics, MetricsMiddleware
from service.routes import decide, health, plan, safety
from service.routes.docs import install_docs
from service.security import ApiKeyMiddleware, BodySizeLimitMiddleware, install_cors, require_api_key
from service.settings import Settings, load_settings, redact_url

log = logging.getLogger(__name__)

DESCRIPTION = """\
An RL-informed LLM planning service for highway driving, after *HighwayLLM*
(Yildirim, Dagda, Fallah, 2024).

* **POST /decide**: a DQN picks the meta-action (`LLC`, `RLC`, `LK`).
* **POST /plan**: similar past trajectories are retrieved with FAISS (cached in Redis) and the
  LLM returns the next three (x, y) waypoints with a reason; invalid or late answers are
  replaced by a deterministic planner, and the answer says so.
* **POST /safety-check**: the LLM judges the RL's proposed lane change (the shipped judge sees
  the proposal and answers safe or the hazard; a paper-style prompt picks an action blind); the
  RL's action runs only when the LLM agrees and the gap rule passes.

Units are SI; the road frame has x along the driving direction and y lateral, downwards
(a left lane change decreases y). Errors have the body `{"detail": ..., "code": ...}`;
invalid requests are 422 with the field and the reason. When the server has an API key,
the planning endpoints need the header `X-API-Key`.
"""


def _version() -> str:
    try:
        return metadata.version("highwayllm")
    except metadata.PackageNotFoundError:
        return "0.0.0"


def endpoint_paths(*routers: APIRouter) -> list[str]:
    """The paths of the routers' endpoints; TypeError for a route that is not one (a mount, a
    websocket): the API key middleware protects paths, and it would be left out."""
    paths = []
    for route in (r for router in routers for r in router.routes):
        if not isinstance(route, APIRoute):
            raise TypeError(f"{route!r} is not an endpoint (APIRoute): no path to protect")
        paths.append(route.path)
    return paths


def set_thread_counts(settings: Settings) -> None:
    """One thread each for torch and FAISS by default: faster and steadier on 2 shared cores."""
    os.environ.setdefault("OMP_NUM_THREADS", str(settings.faiss_threads))
    import faiss
    import torch

    torch.set_num_threads(settings.torch_threads)
    faiss.omp_set_num_threads(settings.faiss_threads)
    try:  # BLAS pools loaded before OMP_NUM_THREADS was set (numpy's OpenBLAS, by the CLI's imports)
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional: only the env variables then
        return
    threadpool_limits(limits=settings.torch_threads, user_api="blas")


def build_services(settings: Settings, metrics: Metrics) -> Services:
    """Load every part once (the lifespan calls this); ValueError / FileNotFoundError name what to fix."""
    from service.llm import create_backend, resolve_prompt
    from service.planner import PlannerConfig, plan_trajectory
    from service.policy import DEFAULT_CHECKPOINT, load_policy
    from service.prediction import PredictionConfig
    from service.retrieval.kb import KnowledgeBase
    from service.safety import safety_check

    settings.check_artifacts()
    set_thread_counts(settings)
    policy = load_policy(settings.policy_checkpoint or DEFAULT_CHECKPOINT)
    kb = KnowledgeBase.load(settings.kb_dir)
    if settings.plan_step_s is not None and abs(settings.plan_step_s - kb.plan_step_s) > 1e-9:
        raise ValueError(
            f"HIGHWAYLLM_PLAN_STEP_S={settings.plan_step_s} disagrees with the knowledge base at {settings.kb_dir}, "
            f"built with plan step {kb.plan_step_s} s: unset it or rebuild the KB with that step")
    llm_config = settings.llm_config()
    planner_config = PlannerConfig(plan_step_s=kb.plan_step_s, safety_gap_rule=settings.safety_gap_rule,
                                   safety_abort=settings.safety_abort,
                                   safety_abort_way_back=settings.safety_abort_way_back,
                                   safety_abort_return=settings.safety_abort_return,
                                   safety_check_return=settings.safety_check_return,
                                   safety_prediction=settings.safety_prediction,
                                   judge_min_p_safe=settings.safety_judge_min_p_safe,
                                   prediction=PredictionConfig(phantom_follower=settings.safety_phantom),
                                   prompt=resolve_prompt(llm_config))
    backend = create_backend(llm_config)
    cache = RetrievalCache(settings.cache_config())
    if cache.enabled:
        up = cache.ping()
        metrics.redis_up.set(1 if up else 0)
        log.info("redis cache at %s: %s", redact_url(settings.redis_url),
                 "up" if up else "DOWN (bypassing until it returns)")
    log.info("ready: policy %s, kb %s (plan step %.2f s), llm %s/%s, %d worker threads", policy.version,
             kb.version, kb.plan_step_s, settings.llm_backend, backend.model if backend else "-",
             settings.worker_threads)
    return Services(settings=settings, metrics=metrics, policy=policy, retriever=kb, cache=cache, backend=backend,
                    planner_config=planner_config, plan=plan_trajectory, safety=safety_check,
                    pool=WorkerPool(settings.worker_threads, settings.max_queued),
                    # A short LLM queue: a call that waits longer than the deadline is wasted work.
                    llm_pool=WorkerPool(settings.llm_workers, max_queued=2 * settings.llm_workers,
                                        name="highwayllm-llm"))


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    services = app.state.prebuilt or build_services(app.state.settings, app.state.metrics)
    app.state.prebuilt = None  # used once: they are closed at shutdown
    app.state.services = services
    try:
        yield
    finally:
        app.state.services = None
        services.close()


def create_app(settings: Settings | None = None, *, services: Services | None = None) -> FastAPI:
    """The app, configured by ``settings`` (default: from the ``HIGHWAYLLM_*`` environment).

    ``services``: parts already loaded by :func:`build_services` (``highwayllm serve``
    loads them before uvicorn starts, so that a start-up error is one line, not a
    traceback); by default the lifespan loads them.
    """
    settings = settings if settings is not None else load_settings()
    if services is not None and services.settings is not settings:
        raise ValueError("create_app: services were built with other settings")
    metrics = services.metrics if services is not None else Metrics()
    app = FastAPI(
        title="HighwayLLM planning service", version=_version(), description=DESCRIPTION, lifespan=lifespan,
        openapi_tags=[{"name": "planning", "description": "Decisions, trajectories and safety checks."},
                      {"name": "operations", "description": "Liveness, readiness and metrics (no API key)."}],
        # No 307 from /plan/ to /plan: Starlette builds its Location from the Host header.
        redirect_slashes=False,
        docs_url=None, redoc_url=None)  # served by service.routes.docs, from local assets
    app.state.settings = settings
    app.state.metrics = metrics
    app.state.api_key = settings.api_key.get_secret_value().encode() if settings.api_key is not None else None
    app.state.services = None
    app.state.prebuilt = services
    install_error_handlers(app)
    # Auth off: no dependency at all (nothing to solve per request, no scheme in the OpenAPI document).
    protected = [Depends(require_api_key)] if settings.api_key is not None else []
    app.include_router(decide.router, dependencies=protected)
    app.include_router(plan.router, dependencies=protected)
    app.include_router(safety.router, dependencies=protected)
    app.include_router(health.router)
    install_docs(app)
    # add_middleware wraps: the last added is the outermost.
    app.add_middleware(BodySizeLimitMiddleware, max_bytes=settings.max_body_bytes)
    if app.state.api_key is not None:  # before the body is read or parsed
        app.add_middleware(ApiKeyMiddleware, api_key=app.state.api_key,
                           protected=endpoint_paths(decide.router, plan.router, safety.router))
    app.add_middleware(MetricsMiddleware, metrics=metrics)
    install_cors(app, settings.cors_origins)
    return app
