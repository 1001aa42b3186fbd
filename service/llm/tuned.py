"""The local backend with the fine-tuned LoRA adapter (the service's default model), and its cards.

``TunedLocalBackend(cfg, lora_path)`` is ``service.llm.local.LocalBackend``
(same model loading, decoding, deadline, locking) plus:

* the GGUF LoRA adapter, by default merged into the base and requantised
  (``LLMConfig.lora_merge``, ``service.llm.merge``: Q8_0 reads prompts ~2x faster than
  the package's Q4_1); with ``lora_merge="off"`` (or a ``lora_scale`` other than 1)
  attached to each llama.cpp context at run time instead (``llama_adapter_lora_init``
  + ``llama_set_adapters_lora``, exactly what ``llama_cpp.Llama(lora_path=...)`` does);
* the safety task's own adapter, the judge (``default_judge_path()``, trained on rollout
  labels), merged into its own copy of the base for the safety context (``choose_adapters``),
  at its own weight type (``LLMConfig.judge_merge``, IQ4_NL: its latency target is 0.3 s);
* the prompts the adapters were trained on, from their JSON cards (``read_adapter_card``):
  ``Adapters.trained``, the planner's style, or with a judge the judge card's (``fast-judge``:
  the planner's ``fast`` plan prompt and the judge's safety prompt), and the position frame.
  The backend does not send them itself: ``service.llm.resolve_prompt`` turns them into the
  planner's and the safety check's ``PromptSpec``;
* ``model`` = base + adapter names, ``adapter`` (``planner+judge``) and ``weights`` (what
  /readyz reports).

``default_adapter_path()`` is the planner adapter shipped in ``service/llm/adapters``.
"""

from __future__ import annotations

import ctypes
import json
import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, cast

from service.llm.base import LLMTask
from service.llm.config import PROMPT_STYLE_NAMES, LLMConfig, PromptStyle
from service.llm.local import LocalBackend, check_gguf, default_model_path
from service.llm.merge import merged_model
from service.llm.prompt_styles import PromptSpec
from service.llm.prompt_styles import prompt_style as _prompt_style

if TYPE_CHECKING:
    from llama_cpp import Llama

log = logging.getLogger(__name__)

ADAPTER_DIR = Path(__file__).resolve().parent / "adapters"
DEFAULT_ADAPTER_NAME = "smollm2-135m-highway-lora.gguf"
#: The safety judge, trained on rollout labels (``training.finetune.judge_data``).
DEFAULT_JUDGE_NAME = "smollm2-135m-highway-judge-lora.gguf"
#: The judges before it, kept for the safety bench: v1 (the ``fast-judge`` prompt, without the
#: prediction) and v2 (``fast-judge-pred``: the prediction, without the rule's verdict).
PREVIOUS_JUDGE_NAMES = {"judge-v1": "smollm2-135m-highway-judge-lora-v1.gguf",
                        "judge-v2": "smollm2-135m-highway-judge-lora-v2.gguf"}


def default_adapter_path() -> Path:
    """The shipped adapter; ValueError when it is missing."""
    path = ADAPTER_DIR / DEFAULT_ADAPTER_NAME
    if not path.is_file():
        raise ValueError(f"no shipped LoRA adapter at {path}; train one with `highwayllm train llm`")
    return path


def default_judge_path() -> Path | None:
    """The shipped judge adapter, None when there is none."""
    path = ADAPTER_DIR / DEFAULT_JUDGE_NAME
    return path if path.is_file() else None


def attach_lora(llm: Llama, lora_path: Path, scale: float = 1.0) -> object:
    """Attach a GGUF LoRA adapter to a loaded ``llama_cpp.Llama``; returns the adapter handle.

    ValueError when llama.cpp refuses the file (wrong architecture, shapes, not an adapter).
    """
    import llama_cpp

    adapter = llama_cpp.llama_adapter_lora_init(llm._model.model, str(lora_path).encode("utf-8"))
    if adapter is None:
        raise ValueError(f"llama.cpp could not load the LoRA adapter {str(lora_path)!r}")
    llm._stack.callback(lambda: llama_cpp.llama_adapter_lora_free(adapter))
    adapters = (llama_cpp.llama_adapter_lora_p_ctypes * 1)(adapter)
    scales = (ctypes.c_float * 1)(scale)
    if llama_cpp.llama_set_adapters_lora(llm._ctx.ctx, adapters, 1, scales):
        raise ValueError(f"llama.cpp could not apply the LoRA adapter {str(lora_path)!r}")
    return adapter


@dataclass(frozen=True)
class AdapterCard:
    """What an adapter's JSON card (``<name>.json`` beside the GGUF) tells the service."""

    prompt_style: str = "paper"  # the prompts it was trained on
    relative: bool = True  # positions relative to the ego in those prompts and answers


def read_adapter_card(lora_path: Path) -> AdapterCard:
    """The card written by ``highwayllm train llm``; the defaults when there is none; ValueError
    on a bad card."""
    card = lora_path.with_suffix(".json")
    if not card.is_file():
        return AdapterCard()
    try:
        d = json.loads(card.read_text())
        style, relative = d.get("prompt_style", "paper"), d.get("relative", True)
    except (json.JSONDecodeError, AttributeError) as exc:
        raise ValueError(f"adapter card {str(card)!r} is not a JSON object: {exc}") from exc
    if style not in PROMPT_STYLE_NAMES:
        raise ValueError(f"adapter card {str(card)!r}: prompt_style {style!r} is not one of {PROMPT_STYLE_NAMES}")
    if not isinstance(relative, bool):
        raise ValueError(f"adapter card {str(card)!r}: relative must be true or false, got {relative!r}")
    return AdapterCard(prompt_style=str(style), relative=relative)


def adapter_prompt_style(lora_path: Path) -> str:
    """The prompt style an adapter was trained on (its card), else ``paper``."""
    return read_adapter_card(lora_path).prompt_style


@dataclass(frozen=True)
class Adapters:
    """The adapters a fine-tuned backend serves and the prompts they were trained on."""

    planner: Path  # answers /plan (and /safety-check without a judge)
    judge: Path | None  # the safety task's own adapter
    trained: PromptSpec  # the cards' style and position frame


def choose_adapters(cfg: LLMConfig, lora_path: Path | None = None,
                    judge_path: Path | str | None = "default") -> Adapters:
    """Which adapters serve (``TunedLocalBackend``'s docstring) and their prompt spec; ValueError
    naming a missing file or a judge that plans unlike its planner."""
    planner = Path(lora_path) if lora_path is not None else default_adapter_path()
    if not planner.is_file():
        raise ValueError(f"LoRA adapter {str(planner)!r}: no such file")
    card = read_adapter_card(planner)
    shipped = judge_path == "default" and cfg.judge_lora_path is None
    if judge_path == "default":
        judge_path = (cfg.judge_lora_path or default_judge_path()) if cfg.use_judge_adapter else None
    judge = Path(judge_path) if judge_path is not None else None
    if judge is not None and not judge.is_file():
        raise ValueError(f"judge LoRA adapter {str(judge)!r}: no such file")
    if shipped and judge is not None and not _plans_alike(card, judge):
        # Another planner adapter (its own prompt style): the shipped judge does not fit it, so
        # the planner answers both tasks, as it was trained to; an explicit judge is an error.
        log.info("the shipped judge does not fit planner %s (style %s): not used", planner.name, card.prompt_style)
        judge = None
    style = card.prompt_style
    if judge is not None:
        style = _judge_style(card.prompt_style, read_adapter_card(judge).prompt_style)
    return Adapters(planner=planner, judge=judge,
                    trained=PromptSpec(style=cast(PromptStyle, style), relative_positions=card.relative))


class TunedLocalBackend(LocalBackend):
    """``LocalBackend`` + a LoRA adapter (module docstring).

    ``judge_path``: the safety task's own adapter (its context answers /safety-check);
    ``"default"`` = the shipped judge when ``cfg.use_judge_adapter`` (``cfg.judge_lora_path``
    overrides it), None = the planner's adapter answers both tasks.  A judge must plan like
    the planner (its card's style shares the planner's plan prompt).  The prompts it is
    sent are the caller's (``service.llm.resolve_prompt`` reads them off the same cards).
    """

    def __init__(self, cfg: LLMConfig, lora_path: Path | None = None, lora_scale: float = 1.0,
                 judge_path: Path | str | None = "default") -> None:
        chosen = choose_adapters(cfg, lora_path, judge_path)
        self.lora_path, self.judge_path = chosen.planner, chosen.judge
        base = Path(cfg.model_path) if cfg.model_path is not None else default_model_path()
        check_gguf(base)  # a clear error before merging
        adapters = {LLMTask.PLAN: self.lora_path, LLMTask.SAFETY: self.judge_path or self.lora_path}
        # Each adapter merged in and requantised (one file each: faster than at run time), at its
        # task's weight type; "off" (or a scale other than 1) = the base with the LoRA at run time.
        weights = {LLMTask.PLAN: cfg.lora_merge, LLMTask.SAFETY: cfg.judge_merge if self.judge_path else cfg.lora_merge}
        if lora_scale != 1.0:
            weights = dict.fromkeys(weights, "off")
        paths = {task: base if w == "off" else merged_model(base, adapters[task], w, cfg.model_cache_dir)
                 for task, w in weights.items()}
        super().__init__(replace(cfg, model_path=paths[LLMTask.PLAN]), task_paths=paths)
        for task, llm in self._llms.items():
            if weights[task] == "off":
                attach_lora(llm, adapters[task], lora_scale)
        described = {task: f"base + LoRA at run time (scale {lora_scale:g})" if w == "off" else f"merged {w.upper()}"
                     for task, w in weights.items()}
        self.weights = (described[LLMTask.PLAN] if len(set(described.values())) == 1 else
                        ", ".join(f"{task.value} {d}" for task, d in described.items()))
        names = list(dict.fromkeys(p.name.removesuffix(".gguf") for p in adapters.values()))
        self.adapter = "+".join(names)
        self.model = f"{base.name.removesuffix('.gguf')}+{self.adapter}"
        log.info("LoRA adapter(s) %s: %s (trained on prompt style %s)", self.adapter, self.weights,
                 chosen.trained.style)


def _plans_alike(planner: AdapterCard, judge_path: Path) -> bool:
    return _prompt_style(read_adapter_card(judge_path).prompt_style)[0] is _prompt_style(planner.prompt_style)[0]


def _judge_style(planner_style: str, judge_style: str) -> str:
    """The style of a planner adapter + a judge adapter: the judge's, when it plans the same way;
    ValueError otherwise (the planner would get prompts it was not trained on)."""
    if _prompt_style(judge_style)[0] is not _prompt_style(planner_style)[0]:
        raise ValueError(f"the judge adapter's prompt style {judge_style!r} plans differently from the planner "
                         f"adapter's {planner_style!r}: train the judge with a style of the same plan prompt")
    return judge_style
