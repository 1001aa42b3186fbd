"""llama.cpp's extra buffer types: on unless the CPU advertises AMX (``LLMConfig.extra_buffers``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from service.llm.config import LLMConfig
from service.llm.local import cpu_has_amx, default_model_path, load_llama

pytestmark = pytest.mark.llm


def test_amx_is_read_from_the_cpu_flags(tmp_path: Path) -> None:
    amx, plain = tmp_path / "amx", tmp_path / "plain"
    amx.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx2 avx512f amx_bf16 amx_tile amx_int8\n")
    plain.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx2 fma\nbugs\t\t: amx_tile_not_a_flag\n")
    assert cpu_has_amx(amx) is True
    assert cpu_has_amx(plain) is False
    assert cpu_has_amx(tmp_path / "missing") is False  # not Linux: no AMX crash to avoid


@pytest.mark.parametrize(("setting", "amx", "expected"), [
    (None, False, True), (None, True, False), (True, True, True), (False, False, False)])
def test_the_buffers_follow_the_setting_and_by_default_the_cpu(monkeypatch: pytest.MonkeyPatch, setting: bool | None,
                                                               amx: bool, expected: bool) -> None:
    import llama_cpp
    import llama_cpp.llama as llama_module

    seen: list[bool] = []

    class Recorder:  # stands in for llama_cpp.Llama, which reads the default params while it loads
        def __init__(self, **_: Any) -> None:
            seen.append(bool(llama_module.llama_cpp.llama_model_default_params().use_extra_bufts))

    monkeypatch.setattr("service.llm.local.cpu_has_amx", lambda: amx)
    monkeypatch.setattr(llama_cpp, "Llama", Recorder)
    load_llama(default_model_path(), LLMConfig(extra_buffers=setting))
    assert seen == [expected]
    assert llama_module.llama_cpp.llama_model_default_params().use_extra_bufts  # restored after the load
