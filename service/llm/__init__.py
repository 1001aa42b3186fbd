"""The LLM layer: backends (local llama.cpp, OpenAI-compatible HTTP, none) behind one interface.

``create_backend`` loads a model once (for ``local``, the fine-tuned model unless
``LLMConfig.use_adapter`` is False) (the app calls it in its lifespan); nothing
heavy happens at import time.
"""

from __future__ import annotations

from service.llm.base import (
    ChatMessage,
    LLMBackend,
    LLMError,
    LLMMalformedError,
    LLMReply,
    LLMTask,
    LLMTimeoutError,
    LLMUnavailableError,
)
from service.llm.config import LLMConfig

__all__ = [
    "ChatMessage", "LLMBackend", "LLMConfig", "LLMError", "LLMMalformedError", "LLMReply", "LLMTask",
    "LLMTimeoutError", "LLMUnavailableError", "create_backend",
]


def create_backend(cfg: LLMConfig) -> LLMBackend | None:
    """The backend ``cfg.backend`` names, ready to answer; None for ``none`` (no LLM: the deterministic
    planner and the gap rule answer alone); ValueError on a bad configuration."""
    if not isinstance(cfg, LLMConfig):
        raise ValueError(f"create_backend needs an LLMConfig, got {type(cfg).__name__}")
    if cfg.backend == "none":
        return None
    if cfg.backend == "local" and cfg.use_adapter:
        from service.llm.tuned import TunedLocalBackend
        return TunedLocalBackend(cfg, lora_path=cfg.lora_path)
    if cfg.backend == "local":
        from service.llm.local import LocalBackend
        return LocalBackend(cfg)
    if cfg.backend == "openai":
        from service.llm.openai import OpenAIBackend
        return OpenAIBackend(cfg)
    raise ValueError(f"unknown LLM backend {cfg.backend!r}")  # LLMConfig validates; defensive
