"""The service's settings select the base or the tuned (LoRA) local model."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from service.llm import create_backend
from service.llm.config import LLMConfig
from service.llm.finetune.backend import default_adapter_path
from service.settings import Settings

pytestmark = pytest.mark.llm


def test_lora_path_selects_the_tuned_backend() -> None:
    adapter = default_adapter_path()
    base = create_backend(LLMConfig(backend="local"))
    tuned = create_backend(LLMConfig(backend="local", lora_path=adapter))
    try:
        assert "+" not in base.model
        assert tuned.model == f"{base.model}+{adapter.stem}"
        # the shipped adapter's card selects the prompts it was trained on
        assert (base.prompt_style, tuned.prompt_style) == ("paper", "guided")
    finally:
        base.close()
        tuned.close()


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
