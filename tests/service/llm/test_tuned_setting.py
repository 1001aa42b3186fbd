"""The service's settings select the base or the tuned (LoRA) local model."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from service.llm import create_backend, resolve_prompt
from service.llm.config import LLMConfig
from service.llm.merge import merged_path
from service.llm.tuned import default_adapter_path, default_judge_path
from service.settings import Settings

pytestmark = pytest.mark.llm


def test_the_tuned_model_is_the_default_and_the_base_one_setting_away(monkeypatch: pytest.MonkeyPatch,
                                                                         tmp_path: Path) -> None:
    adapter = default_adapter_path()
    monkeypatch.setenv("HIGHWAYLLM_MODEL_CACHE", str(tmp_path / "cache"))
    base = create_backend(LLMConfig(backend="local", use_adapter=False))
    tuned = create_backend(LLMConfig(backend="local"))
    try:
        assert "+" not in base.model and base.adapter is None
        judge = default_judge_path()
        assert judge is not None  # the planner and the safety judge, each merged into its own copy
        assert tuned.adapter == f"{adapter.stem}+{judge.stem}" and tuned.model == f"{base.model}+{tuned.adapter}"
        # each merged into the base and requantised at its task's weights, cached
        assert tuned.weights == "plan merged Q8_0, safety merged IQ4_NL"
        assert sorted(p.name for p in (tmp_path / "cache").iterdir()) == sorted(
            [tuned.path.name, merged_path(base.path, judge, "iq4_nl").name])
        # the shipped adapter's card selects the prompts it was trained on
        assert (resolve_prompt(LLMConfig(backend="local", use_adapter=False)).style,
                resolve_prompt(LLMConfig(backend="local")).style) == ("paper", "fast-judge-rule")
    finally:
        base.close()
        tuned.close()
    assert Settings().llm_adapter is True
    monkeypatch.setenv("HIGHWAYLLM_LLM_ADAPTER", "false")
    assert Settings().llm_adapter is False
    monkeypatch.setenv("HIGHWAYLLM_LLM_LORA_PATH", str(adapter))
    with pytest.raises(ValidationError, match="HIGHWAYLLM_LLM_ADAPTER is false"):
        Settings()


def test_lora_path_is_validated(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ValueError, match="local backend only"):
        LLMConfig(backend="none", lora_path=default_adapter_path())
    monkeypatch.setenv("HIGHWAYLLM_LLM_BACKEND", "none")
    monkeypatch.setenv("HIGHWAYLLM_LLM_LORA_PATH", str(default_adapter_path()))
    with pytest.raises(ValidationError, match="HIGHWAYLLM_LLM_LORA_PATH needs HIGHWAYLLM_LLM_BACKEND=local"):
        Settings()
    monkeypatch.setenv("HIGHWAYLLM_LLM_BACKEND", "local")
    monkeypatch.setenv("HIGHWAYLLM_LLM_LORA_PATH", str(tmp_path / "missing.gguf"))
    monkeypatch.setenv("HIGHWAYLLM_KB_DIR", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="LoRA adapter not found .*HIGHWAYLLM_LLM_LORA_PATH"):
        Settings().check_artifacts()


def test_a_judge_adapter_must_plan_like_the_planner() -> None:
    from service.llm.tuned import _judge_style

    assert _judge_style("fast", "fast-judge") == "fast-judge"
    with pytest.raises(ValueError, match="plans differently"):
        _judge_style("guided", "fast-judge")
