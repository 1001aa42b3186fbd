"""A hard, service-level deadline on LLM work, with the LLM layer's own fallback when it is missed.

The backends enforce ``llm_timeout_s`` between tokens, but a long prompt evaluation
cannot be interrupted (on a loaded 2-core machine SmolLM2 took 5-15 s to read a
~750-token prompt against a 2.5 s deadline). So the routes await LLM work for at most
``llm_timeout_s + llm_deadline_margin_s``; past that, or when the LLM pool's queue is
full, they answer at once with the planner's / safety layer's *own* failure path, run
with a stand-in backend that fails immediately (``failed_checks`` = ``llm_deadline`` or
``llm_busy``). The late call keeps running in its thread and its answer is discarded;
a call still queued is cancelled.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import TypeVar

from service.deps import WorkerPool
from service.errors import Unavailable
from service.llm.base import LLMBackend, LLMError, LLMReply, LLMTask
from service.llm.schema import AnswerFormat

T = TypeVar("T")


class LLMDeadlineExceeded(LLMError):
    """The service-level deadline passed before the LLM work finished."""

    check = "llm_deadline"


class LLMBusy(LLMError):
    """The LLM pool's queue was full: the LLM was not asked."""

    check = "llm_busy"


class FailingBackend:
    """Stands in for ``backend`` when its answer cannot arrive in time: every call raises ``error``."""

    def __init__(self, backend: LLMBackend, error: LLMError) -> None:
        self.name = backend.name
        self.model = backend.model
        self.adapter = getattr(backend, "adapter", None)
        self._error = error

    def generate(self, task: LLMTask, messages: list[dict[str, str]], timeout_s: float | None = None,
                 answer: AnswerFormat | None = None) -> LLMReply:
        raise self._error

    def healthy(self) -> bool:
        return True

    def close(self) -> None:
        return None


async def with_llm_deadline(pool: WorkerPool, deadline_s: float, backend: LLMBackend,
                            work: Callable[[LLMBackend], T]) -> tuple[T, bool]:
    """``work(backend)`` in the LLM pool within ``deadline_s``; else ``work(FailingBackend)`` here.

    Returns the result and whether it came from the fallback path. ``work`` must be the
    planner or safety call, which never raises on LLM failure and without a working
    LLM only does sub-millisecond deterministic work (fine on the event loop).
    """
    try:
        job = pool.run(work, backend)
        return await asyncio.wait_for(job, timeout=deadline_s), False
    except Unavailable:  # the LLM pool's queue is full
        return work(FailingBackend(backend, LLMBusy("LLM busy: too many calls waiting"))), True
    except TimeoutError:
        error = LLMDeadlineExceeded(f"no LLM answer within the service deadline of {deadline_s:.2f} s")
        return work(FailingBackend(backend, error)), True


__all__ = ["FailingBackend", "LLMBusy", "LLMDeadlineExceeded", "with_llm_deadline"]
