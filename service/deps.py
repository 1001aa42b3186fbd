"""Dependency providers of the routes (``Annotated[..., Depends(...)]``) and the worker pool.

Everything the routes use is built once by ``create_app``'s lifespan and kept in
``app.state.services`` (:class:`Services`). Routes take the one :data:`ServicesDep`
(each dependency FastAPI solves costs microseconds per request, and the targets are
a couple of milliseconds); tests swap
parts with ``app.dependency_overrides[get_services] = lambda: dataclasses.replace(
services, backend=...)``. The providers are ``async def`` on purpose: FastAPI runs a
plain ``def`` dependency in a thread, and that hop costs far more than the lookup.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import functools
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Annotated, Any, TypeVar

from fastapi import Depends, Request

from client.models import Action, Observation
from service.cache import RetrievalCache
from service.errors import Unavailable
from service.llm.base import LLMBackend
from service.metrics import Metrics
from service.planner import PlannerConfig, PlanOutcome
from service.ports import DecisionPolicy, Neighbour, Retriever
from service.safety import SafetyOutcome
from service.settings import Settings

T = TypeVar("T")

#: ``service.planner.plan_trajectory`` and ``service.safety.safety_check``.
PlanFn = Callable[[Observation, Action, Sequence[Neighbour], LLMBackend | None, PlannerConfig], PlanOutcome]
SafetyFn = Callable[[Observation, Action, LLMBackend | None, PlannerConfig], SafetyOutcome]


class WorkerPool:
    """A bounded thread pool for CPU-bound work (torch, FAISS, llama.cpp), off the event loop.

    At most ``threads`` jobs run and ``max_queued`` wait; past that, :meth:`run` refuses
    at once with 503 ``overloaded`` (and ``Retry-After``) instead of letting the backlog,
    and every queued request's latency, grow without bound when LLM calls take seconds.
    ``pending`` counts jobs until they really finish: a caller that stops waiting (a
    deadline) cancels a queued job, but a running one holds its thread until it ends.
    """

    def __init__(self, threads: int, max_queued: int = 64, name: str = "highwayllm-worker") -> None:
        if threads < 1:
            raise ValueError(f"worker threads must be >= 1, got {threads}")
        if max_queued < 0:
            raise ValueError(f"max_queued must be >= 0, got {max_queued}")
        self.threads = threads
        self.max_queued = max_queued
        self._pending = 0  # submitted and not finished (running + queued)
        self._lock = threading.Lock()
        self._executor = ThreadPoolExecutor(max_workers=threads, thread_name_prefix=name)

    @property
    def pending(self) -> int:
        return self._pending

    def _finished(self, _: concurrent.futures.Future[Any]) -> None:
        with self._lock:
            self._pending -= 1

    async def run(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        with self._lock:
            if self._pending >= self.threads + self.max_queued:
                raise Unavailable(f"overloaded: {self._pending} jobs in the worker pool; retry shortly",
                                  code="overloaded", headers={"Retry-After": "1"})
            self._pending += 1
        future = self._executor.submit(functools.partial(fn, *args, **kwargs))
        future.add_done_callback(self._finished)  # also runs when a queued job is cancelled
        return await asyncio.wrap_future(future)

    def close(self) -> None:
        self._executor.shutdown(wait=True, cancel_futures=True)


class SharedProbe:
    """Runs a blocking health probe on a thread of its own, one at a time, apart from the worker pools.

    Callers that arrive while a probe runs await that one (they must all pass the same probe), so a
    flood of ``/readyz`` costs one thread and one probe at a time, and never a planning thread.
    """

    def __init__(self, name: str = "highwayllm-probe") -> None:
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix=name)
        self._inflight: asyncio.Future[Any] | None = None

    async def run(self, fn: Callable[[], T]) -> T:
        inflight = self._inflight
        if inflight is None or inflight.get_loop() is not asyncio.get_running_loop():
            inflight = asyncio.wrap_future(self._executor.submit(fn))
            inflight.add_done_callback(self._finished)
            self._inflight = inflight
        # shield: a caller that goes away does not cancel the probe the others wait for.
        result: T = await asyncio.shield(inflight)
        return result

    def _finished(self, future: asyncio.Future[Any]) -> None:
        if self._inflight is future:
            self._inflight = None

    def close(self) -> None:
        self._executor.shutdown(wait=True, cancel_futures=True)


@dataclass
class Services:
    """The parts of a running app, loaded once by the lifespan."""

    settings: Settings
    metrics: Metrics
    policy: DecisionPolicy
    retriever: Retriever
    cache: RetrievalCache
    backend: LLMBackend | None  # None: backend none, no LLM
    planner_config: PlannerConfig
    plan: PlanFn
    safety: SafetyFn
    pool: WorkerPool  # FAISS, Redis, features: sub-millisecond jobs
    llm_pool: WorkerPool  # LLM calls (seconds): kept apart so that they never starve retrieval
    probe: SharedProbe = field(default_factory=SharedProbe)  # /readyz: never in the pools above

    def close(self) -> None:
        for close in (self.pool.close, self.llm_pool.close, self.probe.close, self.cache.close):
            close()
        if self.backend is not None:
            self.backend.close()


async def get_services(request: Request) -> Services:
    services: Services | None = getattr(request.app.state, "services", None)
    if services is None:
        # Only when the app is served without running its lifespan (a wiring bug).
        raise RuntimeError("the app's lifespan has not run: serve it with uvicorn or `with TestClient(app)`")
    return services


ServicesDep = Annotated[Services, Depends(get_services)]


async def get_metrics(request: Request) -> Metrics:
    """The app's metrics (they exist before the lifespan runs: /metrics needs no loaded parts)."""
    metrics: Metrics = request.app.state.metrics
    return metrics


MetricsDep = Annotated[Metrics, Depends(get_metrics)]
