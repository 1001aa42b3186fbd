"""Settings: env prefix, defaults, validation messages, artefact checks, the env-var list."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from service.settings import ENV_PREFIX, Settings, env_var_names, load_settings


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    for name in list(os.environ):
        if name.startswith(ENV_PREFIX):
            monkeypatch.delenv(name)


def test_defaults_suit_a_two_core_machine() -> None:
    s = Settings()
    assert s.redis_url == "redis://127.0.0.1:6379/0"
    assert s.retrieval_k == 3 and s.worker_threads == 2
    # llama.cpp reads prompts ~2x faster with both cores (bench/llm.py); torch and FAISS stay on one
    assert s.torch_threads == 1 and s.faiss_threads == 1 and s.llm_threads == 2
    assert s.api_key is None and s.cors_origins == [] and s.cache_enabled
    assert 0 < s.redis_timeout_s <= 0.1


def test_reads_prefixed_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("HIGHWAYLLM_KB_DIR", str(tmp_path))
    monkeypatch.setenv("HIGHWAYLLM_RETRIEVAL_K", "5")
    monkeypatch.setenv("HIGHWAYLLM_CACHE_ENABLED", "false")
    monkeypatch.setenv("HIGHWAYLLM_API_KEY", "s3cret")
    monkeypatch.setenv("HIGHWAYLLM_CORS_ORIGINS", "http://a.example, https://b.example")
    monkeypatch.setenv("HIGHWAYLLM_LLM_BACKEND", "none")
    s = Settings()
    assert s.kb_dir == tmp_path and s.retrieval_k == 5 and not s.cache_enabled
    assert s.api_key is not None and s.api_key.get_secret_value() == "s3cret"
    assert "s3cret" not in repr(s)  # secrets are not printed
    assert s.cors_origins == ["http://a.example", "https://b.example"]
    assert s.llm_backend == "none"


def test_the_judge_serves_its_operating_point_unless_told_to_take_the_greedy_verdict(
        monkeypatch: pytest.MonkeyPatch) -> None:
    from service.planner.config import JUDGE_MIN_P_SAFE, PlannerConfig

    assert Settings().safety_judge_min_p_safe == JUDGE_MIN_P_SAFE == PlannerConfig().judge_min_p_safe == 0.58
    monkeypatch.setenv(ENV_PREFIX + "SAFETY_JUDGE_MIN_P_SAFE", "0")
    assert Settings().safety_judge_min_p_safe == 0.0


@pytest.mark.parametrize(("name", "value", "message"), [
    ("HIGHWAYLLM_REDIS_URL", "http://127.0.0.1:6379", "must start with redis://"),
    ("HIGHWAYLLM_REDIS_URL", "redis://127.0.0.1:notaport/0", "bad port"),
    ("HIGHWAYLLM_REDIS_URL", "redis:///0", "no host"),
    ("HIGHWAYLLM_RETRIEVAL_K", "0", "HIGHWAYLLM_RETRIEVAL_K"),
    ("HIGHWAYLLM_RETRIEVAL_K", "three", "HIGHWAYLLM_RETRIEVAL_K"),
    ("HIGHWAYLLM_LLM_BACKEND", "gpt", "HIGHWAYLLM_LLM_BACKEND"),
    ("HIGHWAYLLM_CACHE_QUANTUM", "0", "HIGHWAYLLM_CACHE_QUANTUM"),
    ("HIGHWAYLLM_OPENAI_BASE_URL", "ftp://x", "must be an http:// or https:// URL"),
    ("HIGHWAYLLM_CORS_ORIGINS", "a.example", "must be '*' or start with http"),
    ("HIGHWAYLLM_SAFETY_JUDGE_MIN_P_SAFE", "1", "HIGHWAYLLM_SAFETY_JUDGE_MIN_P_SAFE"),
    ("HIGHWAYLLM_SAFETY_JUDGE_MIN_P_SAFE", "-0.1", "HIGHWAYLLM_SAFETY_JUDGE_MIN_P_SAFE"),
    ("HIGHWAYLLM_LLM_JUDGE_MERGE", "q4_0", "HIGHWAYLLM_LLM_JUDGE_MERGE"),
])
def test_bad_values_fail_fast_naming_the_variable(monkeypatch: pytest.MonkeyPatch, name: str, value: str,
                                                  message: str) -> None:
    monkeypatch.setenv(name, value)
    with pytest.raises(ValueError, match=re.escape(message)):
        load_settings()


def test_unknown_variables_are_reported_with_the_closest_name(monkeypatch: pytest.MonkeyPatch,
                                                              caplog: pytest.LogCaptureFixture) -> None:
    from service.settings import unknown_env_vars

    monkeypatch.setenv("HIGHWAYLLM_REDIS_ULR", "redis://x:1/0")
    monkeypatch.setenv("HIGHWAYLLM_NO_INSTALL", "1")  # read by scripts/redis.sh, not a setting
    assert unknown_env_vars() == ["HIGHWAYLLM_REDIS_ULR (did you mean HIGHWAYLLM_REDIS_URL?)"]
    with caplog.at_level("WARNING", logger="service.settings"):
        assert load_settings().redis_url == "redis://127.0.0.1:6379/0"
    assert "HIGHWAYLLM_REDIS_ULR" in caplog.text


def test_unknown_setting_is_rejected() -> None:
    with pytest.raises(ValueError, match="HIGHWAYLLM_NO_SUCH_SETTING"):
        load_settings(no_such_setting=1)


def test_openai_backend_needs_url_and_model(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HIGHWAYLLM_LLM_BACKEND", "openai")
    with pytest.raises(ValueError, match="HIGHWAYLLM_OPENAI_BASE_URL and HIGHWAYLLM_OPENAI_MODEL"):
        load_settings()
    monkeypatch.setenv("HIGHWAYLLM_OPENAI_BASE_URL", "http://127.0.0.1:8080/v1")
    monkeypatch.setenv("HIGHWAYLLM_OPENAI_MODEL", "smollm2")
    assert load_settings().openai_model == "smollm2"


def test_missing_artefacts_name_the_path_and_the_command(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"knowledge base not found at .*nokb.*highwayllm kb build"):
        Settings(kb_dir=tmp_path / "nokb").check_artifacts()
    with pytest.raises(FileNotFoundError, match=r"policy checkpoint not found at .*x\.pt.*highwayllm train dqn"):
        Settings(kb_dir=tmp_path, policy_checkpoint=tmp_path / "x.pt").check_artifacts()
    with pytest.raises(FileNotFoundError, match="GGUF model not found"):
        Settings(kb_dir=tmp_path, llm_model_path=tmp_path / "m.gguf").check_artifacts()
    Settings(kb_dir=tmp_path).check_artifacts()


def test_env_var_names_cover_every_field() -> None:
    names = env_var_names()
    assert len(names) == len(Settings.model_fields) == len(set(names))
    assert {"HIGHWAYLLM_REDIS_URL", "HIGHWAYLLM_KB_DIR", "HIGHWAYLLM_API_KEY", "HIGHWAYLLM_LLM_BACKEND",
            "HIGHWAYLLM_WORKER_THREADS", "HIGHWAYLLM_CACHE_TTL_S"} <= set(names)
    assert all(n.startswith("HIGHWAYLLM_") and n.isupper() for n in names)


def test_urls_in_errors_never_show_a_password(monkeypatch: pytest.MonkeyPatch) -> None:
    from service.settings import redact_url

    assert redact_url("redis://:s3cr3t@redis:6379/0") == "redis://:***@redis:6379/0"
    assert redact_url("rediss://user:s3cr3t@h/0?password=x2&db=1") == "rediss://user:***@h/0?password=***&db=1"
    assert redact_url("redis://127.0.0.1:6379/0") == "redis://127.0.0.1:6379/0"
    monkeypatch.setenv("HIGHWAYLLM_REDIS_URL", "redis://:s3cr3t@redis:badport/0")
    with pytest.raises(ValueError, match="bad port") as err:
        load_settings()
    assert "s3cr3t" not in str(err.value)


def test_every_llm_and_cache_field_comes_from_a_setting_or_says_why_not() -> None:
    from dataclasses import fields

    from service.cache import CacheConfig
    from service.llm.config import LLMConfig
    from service.settings import CACHE_SETTINGS, LLM_DEFAULTS, LLM_DERIVED, LLM_SETTINGS

    llm = [f.name for f in fields(LLMConfig)]
    assert sorted([*LLM_SETTINGS, *LLM_DERIVED, *LLM_DEFAULTS]) == sorted(llm)  # each once, none left out
    assert sorted(CACHE_SETTINGS) == sorted(f.name for f in fields(CacheConfig))
    assert set(LLM_SETTINGS.values()) | set(CACHE_SETTINGS.values()) <= set(Settings.model_fields)


def test_settings_reach_the_llm_and_cache_configurations(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Non-default values of every mapped setting arrive in ``LLMConfig`` / ``CacheConfig`` unchanged."""
    env = {"LLM_BACKEND": "openai", "OPENAI_BASE_URL": "http://llm.test/v1", "OPENAI_MODEL": "m",
           "OPENAI_API_KEY": "sk-1", "LLM_THREADS": "1", "LLM_CTX": "1024", "LLM_SEED": "7",
           "LLM_TIMEOUT_S": "1.5", "LLM_RELATIVE_POSITIONS": "false", "LLM_PROMPT_STYLE": "compact",
           "LLM_ADAPTER": "false", "LLM_JUDGE_ADAPTER": "false", "LLM_LORA_MERGE": "f16",
           "LLM_JUDGE_MERGE": "q8_0", "MODEL_CACHE": str(tmp_path), "LLM_MODEL_PATH": str(tmp_path / "m.gguf"),
           "REDIS_URL": "redis://10.0.0.1:6380/2", "CACHE_ENABLED": "false", "CACHE_TTL_S": "60",
           "CACHE_QUANTUM": "0.2", "CACHE_PREFIX": "x", "REDIS_TIMEOUT_S": "0.2", "REDIS_RETRY_S": "9"}
    for name, value in env.items():
        monkeypatch.setenv(ENV_PREFIX + name, value)
    s = Settings()
    llm, cache = s.llm_config(), s.cache_config()
    assert (llm.backend, llm.openai_base_url, llm.openai_model, llm.openai_api_key) == (
        "openai", "http://llm.test/v1", "m", "sk-1")
    assert (llm.n_threads, llm.n_ctx, llm.seed, llm.timeout_s) == (1, 1024, 7, 1.5)
    assert (llm.relative_positions, llm.prompt_style, llm.use_adapter, llm.use_judge_adapter) == (
        False, "compact", False, False)
    assert (llm.lora_merge, llm.judge_merge, llm.model_cache_dir, llm.model_path) == (
        "f16", "q8_0", tmp_path, tmp_path / "m.gguf")
    assert (cache.url, cache.enabled, cache.ttl_s, cache.quantum, cache.prefix, cache.timeout_s, cache.retry_s) == (
        "redis://10.0.0.1:6380/2", False, 60, 0.2, "x", 0.2, 9.0)
    # an adapter only for local models, whatever HIGHWAYLLM_LLM_ADAPTER says
    monkeypatch.setenv(ENV_PREFIX + "LLM_ADAPTER", "true")
    assert Settings().llm_config().use_adapter is False
