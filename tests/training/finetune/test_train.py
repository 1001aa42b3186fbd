"""A tiny real fine-tuning run: the adapter changes, exports to GGUF, and llama.cpp applies it
offline through the local backend with the same effect transformers measures."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from client.models import Action
from service.llm.base import LLMTask
from training.finetune.data import Example

pytestmark = [pytest.mark.slow, pytest.mark.llm]

ANSWER = '{"action": "RLC", "reason": "RLC: right lane ahead 60 m (+2.0 m/s), no vehicle behind"}'


def _examples() -> list[Example]:
    msgs = [{"role": "system", "content": "Choose LLC, RLC or LK. Answer JSON."},
            {"role": "user", "content": "vx 30.0. lane 1/3. right: ahead 60.0 vx 32.0, behind none."}]
    return [Example(task=LLMTask.SAFETY, messages=msgs, answer=ANSWER, maneuver=Action.RLC, source="1/1/0")]


def _llama_nll(llm, prompt_ids: list[int], answer_ids: list[int]) -> float:
    """Mean negative log-likelihood [nats/token] of ``answer_ids`` after ``prompt_ids`` in llama.cpp."""
    import llama_cpp

    llm.reset()
    llm.eval(prompt_ids)
    total = 0.0
    for tok in answer_ids:
        # the last position's logits (Llama.scores holds them only with logits_all=True)
        ptr = llama_cpp.llama_get_logits_ith(llm._ctx.ctx, -1)
        logits = np.ctypeslib.as_array(ptr, shape=(llm.n_vocab(),)).astype(np.float64)
        total -= logits[tok] - (logits.max() + math.log(np.exp(logits - logits.max()).sum()))
        llm.eval([tok])
    return total / len(answer_ids)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    import torch

    from training.finetune.train import TrainConfig, encode, train_lora

    out = tmp_path_factory.mktemp("lora")
    cfg = TrainConfig(steps=4, examples_per_step=1, lora_layers=2, lora_rank=4, lora_alpha=8.0,
                      learning_rate=3e-2, warmup_steps=0, val_examples=0, seed=0)
    result = train_lora(_examples(), cfg, out, progress=False)
    from transformers import AutoTokenizer

    from service.llm.local import default_model_path

    path = default_model_path()
    tokenizer = AutoTokenizer.from_pretrained(str(path.parent), gguf_file=path.name)
    p_ids, a_ids = encode(tokenizer, _examples()[0])
    torch.set_num_threads(1)
    return out, result, p_ids, a_ids


def test_training_changes_the_adapter(tiny_run) -> None:
    from safetensors.numpy import load_file

    out, result, _, _ = tiny_run
    assert len(result.history) == 4 and all(math.isfinite(h["loss"]) for h in result.history)
    assert result.history[-1]["loss"] < result.history[0]["loss"]  # it learns the one example
    state = load_file(str(out / "adapter_model.safetensors"))
    b = [v for k, v in state.items() if "lora_B" in k]
    assert len(b) == 2 * 7 and all(np.any(v != 0) for v in b)  # peft starts B at zero
    assert (out / "loss_curve.png").stat().st_size > 1000 and (out / "train_config.json").exists()


def test_gguf_adapter_loads_offline_and_agrees_with_transformers(tiny_run) -> None:
    from service.llm.config import LLMConfig
    from service.llm.local import LocalBackend
    from service.llm.schema import parse_safety_answer
    from service.llm.tuned import TunedLocalBackend
    from training.finetune.export import export_gguf_adapter

    out, result, p_ids, a_ids = tiny_run
    gguf_path = export_gguf_adapter(out, out / "adapter.gguf")
    cfg = LLMConfig(n_threads=1, timeout_s=60.0, lora_merge="off")
    tuned = TunedLocalBackend(cfg, lora_path=gguf_path)
    merged = TunedLocalBackend(replace(cfg, lora_merge="q8_0"), lora_path=gguf_path)
    base = LocalBackend(cfg)
    try:
        nll_tuned = _llama_nll(tuned._llms[LLMTask.SAFETY], p_ids, a_ids)
        nll_merged = _llama_nll(merged._llms[LLMTask.SAFETY], p_ids, a_ids)
        nll_base = _llama_nll(base._llms[LLMTask.SAFETY], p_ids, a_ids)
        # transformers measured the same answer's loss before and after the steps: the
        # adapter applied by llama.cpp (Q4_1 base) must move it the same way, by about as much.
        drop_hf = result.history[0]["loss"] - result.history[-1]["loss"]
        drop_cpp = nll_base - nll_tuned
        assert drop_cpp > 0.5 * drop_hf > 0
        # Merged into the base and requantised to Q8_0 (service.llm.merge), it is the same model:
        # the loss moves by far less than the adapter moved it.
        assert abs(nll_merged - nll_tuned) < 0.1 * drop_cpp
        assert merged.weights == "merged Q8_0" and tuned.weights.startswith("base + LoRA at run time")
        reply = tuned.generate(LLMTask.SAFETY, _examples()[0].messages)
        assert parse_safety_answer(reply.text).action is Action.RLC
        assert "+" in tuned.model
    finally:
        tuned.close()
        merged.close()
        base.close()


def test_train_llm_cli_writes_an_adapter_with_its_card(tmp_path) -> None:
    """`highwayllm train llm` end to end (tiny): examples, adapter.gguf, and the card that tells
    the service which prompts the adapter expects; the service then sends that style."""
    import json

    from highwayllm.cli import main
    from service.llm import PromptSpec, resolve_prompt
    from service.llm.config import LLMConfig
    from service.llm.tuned import TunedLocalBackend

    out = tmp_path / "run"
    assert main(["train", "llm", "--out", str(out), "--prompt-style", "guided", "--plan-per-maneuver", "1",
                 "--safety-per-maneuver", "1", "--steps", "1", "--examples-per-step", "1", "--lora-layers", "1",
                 "--lora-rank", "2", "--warmup-steps", "0", "--val-examples", "0"]) == 0
    card = json.loads((out / "adapter.json").read_text())
    assert card["prompt_style"] == "guided" and card["relative"] is True
    assert card["counts"] == {a: {"plan": 1, "safety": 1} for a in ("LLC", "RLC", "LK")}
    assert len((out / "examples.jsonl").read_text().splitlines()) == 6
    cfg = LLMConfig(n_threads=1, lora_merge="off", lora_path=out / "adapter.gguf")
    assert resolve_prompt(cfg) == PromptSpec("guided", relative_positions=True)
    assert resolve_prompt(replace(cfg, prompt_style="paper", relative_positions=False)) == PromptSpec(
        "paper", relative_positions=False)  # the configuration wins
    backend = TunedLocalBackend(cfg, lora_path=cfg.lora_path)
    try:
        assert backend.judge_path is None  # the shipped judge plans unlike a guided planner
    finally:
        backend.close()
