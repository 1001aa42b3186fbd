"""Backend ``none``: no LLM at all; the deterministic planner answers on its own."""

from __future__ import annotations

from typing import TYPE_CHECKING

from service.llm.base import ChatMessage, LLMReply, LLMTask, LLMUnavailableError

if TYPE_CHECKING:
    from service.llm.schema import AnswerFormat


class NoneBackend:
    """Selects the deterministic retrieval + kinematics planner (reported as ``retrieval``)."""

    name = "none"
    model = "none"
    relative_positions = False
    prompt_style = "paper"  # no prompt is ever sent

    def generate(self, task: LLMTask, messages: list[ChatMessage], timeout_s: float | None = None,
                 answer: AnswerFormat | None = None) -> LLMReply:
        # The planner never calls this for backend "none"; reaching it is a wiring bug.
        raise LLMUnavailableError("backend 'none' has no LLM; the deterministic planner answers")

    def healthy(self) -> bool:
        return True

    def close(self) -> None:
        return None
