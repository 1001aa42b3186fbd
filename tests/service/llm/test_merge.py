"""The merged fine-tuned model: cache naming, refusals, and the `highwayllm llm merge` command.

That merging preserves the adapter's effect is tested against llama.cpp's run-time LoRA in
tests/training/finetune/test_train.py (the same answer's loss, merged vs applied at run time).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from highwayllm.cli import main
from service.llm.local import default_model_path
from service.llm.merge import merge_lora, merged_model, merged_path
from service.llm.tuned import default_adapter_path


def test_the_cache_name_follows_the_adapter_content(tmp_path: Path) -> None:
    base, adapter = default_model_path(), default_adapter_path()
    copy = tmp_path / adapter.name
    copy.write_bytes(adapter.read_bytes())
    assert merged_path(base, adapter, "q8_0", tmp_path) == merged_path(base, copy, "q8_0", tmp_path)
    copy.write_bytes(adapter.read_bytes()[:-1] + b"\0")  # another adapter under the same name
    assert merged_path(base, adapter, "q8_0", tmp_path) != merged_path(base, copy, "q8_0", tmp_path)
    assert merged_path(base, adapter, "q8_0", tmp_path).name.endswith("-q8_0.gguf")


def test_a_file_that_is_not_an_adapter_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="not a GGUF LoRA adapter"):
        merge_lora(default_model_path(), default_model_path(), tmp_path / "out.gguf")
    with pytest.raises(ValueError, match="one of q8_0, iq4_nl, f16, got .q4_0"):
        merged_model(default_model_path(), default_adapter_path(), "q4_0", tmp_path)


def test_the_merge_command_names_a_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["llm", "merge", "--adapter", str(tmp_path / "missing.gguf")]) == 2
    err = capsys.readouterr().err
    assert "--adapter" in err and "missing.gguf" in err


def test_an_unwritable_cache_names_the_settings_that_fix_it(tmp_path: Path) -> None:
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    with pytest.raises(ValueError, match="HIGHWAYLLM_MODEL_CACHE.*HIGHWAYLLM_LLM_LORA_MERGE=off"):
        merged_model(default_model_path(), default_adapter_path(), "q8_0", blocked / "cache")


def test_every_merge_setting_has_a_llama_cpp_file_type() -> None:
    from service.llm.config import MERGE_WEIGHTS
    from service.llm.merge import FTYPE_NAMES

    assert set(FTYPE_NAMES) == set(MERGE_WEIGHTS) - {"off"}  # the setting's values and the quantiser's agree
