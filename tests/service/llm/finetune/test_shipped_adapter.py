"""The adapter shipped in service/llm/adapters loads offline and answers through the local backend."""

from __future__ import annotations

import pytest

from service.llm.base import LLMTask

pytestmark = [pytest.mark.llm, pytest.mark.slow]


def test_shipped_adapter_loads_and_answers_a_heldout_state() -> None:
    from service.llm.config import LLMConfig
    from service.llm.tuned import TunedLocalBackend, adapter_prompt_style, default_adapter_path
    from service.llm.prompt_styles import prompt_style
    from service.llm.schema import parse_safety_answer
    from service.retrieval.windows import observation_at
    from sim.data.highd import read_recording
    from sim.data.sample import sample_recordings

    path = default_adapter_path()
    assert path.stat().st_size < 8_000_000  # an adapter, not a copy of the base model
    rec = read_recording(sample_recordings("heldout")[0])
    vid = int(rec.tracks["id"].iloc[0])
    frame = int(rec.tracks.loc[rec.tracks["id"] == vid, "frame"].iloc[10])
    obs = observation_at(rec, vid, frame)
    backend = TunedLocalBackend(LLMConfig(n_threads=1, timeout_s=120.0))
    try:
        # the style its card names, the one it was trained on
        assert backend.prompt_style == adapter_prompt_style(path) == "fast"
        _, safety_messages = prompt_style(backend.prompt_style)
        reply = backend.generate(LLMTask.SAFETY, safety_messages(obs))
        answer = parse_safety_answer(reply.text)
        assert answer.reason.startswith(f"{answer.action.value}:")  # the trained reason format
    finally:
        backend.close()


def test_missing_adapter_is_a_clear_error(tmp_path) -> None:
    from service.llm.config import LLMConfig
    from service.llm.tuned import TunedLocalBackend

    with pytest.raises(ValueError, match="no such file"):
        TunedLocalBackend(LLMConfig(), lora_path=tmp_path / "missing.gguf")
