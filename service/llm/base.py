"""The backend interface every LLM implementation offers, and its errors.

A backend turns chat messages into one JSON object constrained by the task's schema
(``service.llm.schema``): the function ``predict_next_states`` for planning, the
action schema for the safety check.  It never interprets the answer: parsing and
validation live in ``service.planner`` and ``service.safety``, shared by all backends.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    from service.llm.schema import AnswerFormat

#: A chat message as OpenAI-compatible APIs take it: {"role": ..., "content": ...}.
ChatMessage = dict[str, str]


class LLMTask(str, Enum):
    """What an LLM call is for; each task has its own schema and token budget."""

    PLAN = "plan"  # predict_next_states: three waypoints and a reason
    SAFETY = "safety"  # choose an action and give a reason


class LLMError(Exception):
    """An LLM call failed; ``check`` names the failure in responses.

    ``reply`` holds the answer when one arrived (a late or malformed one), for token counts.
    """

    check = "llm_error"

    def __init__(self, message: str, reply: LLMReply | None = None) -> None:
        super().__init__(message)
        self.reply = reply


class LLMTimeoutError(LLMError):
    """The answer was not complete within the per-request deadline."""

    check = "llm_timeout"


class LLMUnavailableError(LLMError):
    """The backend could not be reached or refused the request."""

    check = "llm_unavailable"


class LLMMalformedError(LLMError):
    """The backend answered, but not with the requested JSON object."""

    check = "schema"


@dataclass(frozen=True)
class LLMReply:
    """One completed LLM answer."""

    text: str  # the JSON object as text (function arguments or constrained content)
    model: str
    prompt_tokens: int
    completion_tokens: int  # answer tokens, generated and forced
    elapsed_ms: float  # wall-clock time of the call [ms]
    forced_tokens: int = 0  # answer tokens the format fixed, fed as a batch (jump-forward decoding)
    #: Jump-forward decoding: the first integer slot's allowed characters and their probabilities at its
    #: first choice (a judge's verdict digit, ``jump_forward.Decoded``); () where the backend has none.
    first_choice: tuple[tuple[str, float], ...] = ()


@runtime_checkable
class LLMBackend(Protocol):
    """An LLM behind one interface: transport only, messages and an answer format in, text out.

    What the messages say (prompt style, position frame) is the caller's
    (``service.llm.prompt_styles.PromptSpec``); "no LLM" is no backend (``None``).
    """

    name: str  # "local" | "openai"
    model: str  # model name for responses

    def generate(self, task: LLMTask, messages: list[ChatMessage], timeout_s: float | None = None,
                 answer: AnswerFormat | None = None) -> LLMReply:
        """Answer ``messages`` with one JSON object of the format ``answer`` (None = the task's
        default, ``service.llm.schema.DEFAULT_FORMATS``) within ``timeout_s`` [s]
        (None = the configured ``LLMConfig.timeout_s``).

        Raises an ``LLMError`` subclass on failure (timeout, unreachable, malformed).
        """
        ...

    def healthy(self) -> bool: ...

    def close(self) -> None: ...
