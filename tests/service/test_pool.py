"""The bounded worker pool: work runs off the event loop; a full queue is a 503, not a growing backlog."""

from __future__ import annotations

import asyncio
import dataclasses
import threading

import httpx
import pytest

from service.app import create_app
from service.deps import WorkerPool, get_services
from service.errors import Unavailable
from tests.service.conftest import Body, MakeSettings


async def test_runs_off_the_event_loop_thread() -> None:
    pool = WorkerPool(2)
    try:
        name = await pool.run(lambda: threading.current_thread().name)
        assert name.startswith("highwayllm-worker") and name != threading.current_thread().name
        assert await pool.run(divmod, 7, 2) == (3, 1)
        with pytest.raises(ZeroDivisionError):  # errors of the job reach the caller
            await pool.run(divmod, 1, 0)
        assert pool.pending == 0
    finally:
        pool.close()


async def test_full_queue_refuses_at_once() -> None:
    pool = WorkerPool(1, max_queued=1)
    gate = threading.Event()
    try:
        running = asyncio.create_task(pool.run(gate.wait, 10))
        queued = asyncio.create_task(pool.run(gate.wait, 10))
        await asyncio.sleep(0.05)
        assert pool.pending == 2
        with pytest.raises(Unavailable) as err:
            await pool.run(int)
        assert err.value.code == "overloaded" and err.value.status_code == 503
        gate.set()
        assert await running and await queued
        assert pool.pending == 0 and await pool.run(int) == 0
    finally:
        gate.set()
        pool.close()


def test_bad_sizes_are_refused() -> None:
    with pytest.raises(ValueError, match="worker threads"):
        WorkerPool(0)
    with pytest.raises(ValueError, match="max_queued"):
        WorkerPool(1, max_queued=-1)


async def test_overloaded_app_answers_503_with_retry_after(make_settings: MakeSettings, example_body: Body) -> None:
    app = create_app(make_settings())
    gate = threading.Event()
    async with app.router.lifespan_context(app):
        real = app.state.services

        def slow_plan(*args):
            gate.wait(10)  # an LLM that takes its time
            return real.plan(*args)

        services = dataclasses.replace(real, plan=slow_plan, pool=WorkerPool(1, max_queued=0))
        app.dependency_overrides[get_services] = lambda: services
        try:
            async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test") as c:
                first = asyncio.create_task(c.post("/plan", json=example_body))
                for _ in range(200):
                    if services.pool.pending:
                        break
                    await asyncio.sleep(0.01)
                r = await c.post("/plan", json=example_body)
                assert r.status_code == 503
                assert r.headers["retry-after"] == "1"
                assert r.json()["code"] == "overloaded"
                # Endpoints that need no worker still answer.
                assert (await c.get("/healthz")).status_code == 200
                gate.set()
                assert (await first).status_code == 200
        finally:
            gate.set()
            services.pool.close()
