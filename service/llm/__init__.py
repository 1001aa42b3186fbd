"""The LLM layer: backends (local llama.cpp, OpenAI-compatible HTTP) behind one interface.

``create_backend`` loads a model once (for ``local``, the fine-tuned model unless
``LLMConfig.use_adapter`` is False) (the app calls it in its lifespan); nothing
heavy happens at import time.  ``resolve_prompt`` says which prompts to send it.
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
from service.llm.prompt_styles import PromptSpec

__all__ = [
    "ChatMessage", "LLMBackend", "LLMConfig", "LLMError", "LLMMalformedError", "LLMReply", "LLMTask",
    "LLMTimeoutError", "LLMUnavailableError", "PromptSpec", "create_backend", "resolve_prompt",
]


def resolve_prompt(cfg: LLMConfig) -> PromptSpec:
    """The prompts the planner and the safety check send to ``cfg``'s LLM.

    ``cfg.prompt_style`` and ``cfg.relative_positions`` where set; else, for the fine-tuned local
    backend, what its adapters were trained on (their cards, ``service.llm.tuned.choose_adapters``);
    else ``paper`` with ego-relative positions: small numbers are fewer tokens and easier for a
    small model (bench/llm.py, SmolLM2-135M: 8/8 relative answers valid vs 6/8 absolute ones
    locally, 3/8 vs 0/8 behind llama.cpp's server).  ValueError as ``choose_adapters``.
    """
    trained = PromptSpec()
    if cfg.backend == "local" and cfg.use_adapter:
        from service.llm.tuned import choose_adapters
        trained = choose_adapters(cfg, cfg.lora_path).trained
    relative = trained.relative_positions if cfg.relative_positions is None else cfg.relative_positions
    return PromptSpec(style=cfg.prompt_style or trained.style, relative_positions=relative)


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
