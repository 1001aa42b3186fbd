"""Settings of the planning service: one pydantic-settings model, env prefix ``HIGHWAYLLM_``.

Every field is read from the environment variable ``HIGHWAYLLM_<FIELD>`` (upper case),
e.g. ``HIGHWAYLLM_REDIS_URL``. Values are validated when ``Settings()`` is built, so a
bad value fails fast with a message naming the variable; artefacts on disk (the
knowledge base, the policy checkpoint) are checked by :meth:`Settings.check_artifacts`,
which ``create_app``'s lifespan and ``highwayllm serve`` call before serving.
"""

from __future__ import annotations

import difflib
import logging
import os
import re
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal
from urllib.parse import urlsplit

from pydantic import Field, SecretStr, ValidationError, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from service.llm.config import LLMConfig, MergeWeights, PromptStyle
from service.planner.config import JUDGE_MIN_P_SAFE, AbortReturn

if TYPE_CHECKING:
    from service.cache import CacheConfig

log = logging.getLogger(__name__)

ENV_PREFIX = "HIGHWAYLLM_"

#: What builds each artefact, quoted in start-up errors.
KB_BUILD_COMMAND = "highwayllm kb build"
POLICY_TRAIN_COMMAND = "highwayllm train dqn"


class Settings(BaseSettings):
    """Configuration of one service process (all durations in seconds)."""

    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, extra="forbid", frozen=True,
                                      case_sensitive=False)

    # --- artefacts -------------------------------------------------------------------
    kb_dir: Path = Field(default=Path("artifacts/kb"),
                         description="Folder of the knowledge-base artefacts (FAISS index + metadata).")
    policy_checkpoint: Path | None = Field(
        default=None, description="DQN checkpoint; None = the checkpoint shipped with service.policy.")

    # --- retrieval + Redis cache -----------------------------------------------------
    retrieval_k: int = Field(default=3, ge=1, le=32, description="Neighbours retrieved per /plan.")
    redis_url: str = Field(default="redis://127.0.0.1:6379/0",
                           description="Redis of the retrieval cache: redis://[:password@]host:port/db, rediss:// "
                                       "for TLS (?ssl_ca_certs=/path for a private CA), or unix:///path.")
    cache_enabled: bool = Field(default=True, description="Cache retrieval results in Redis.")
    cache_ttl_s: int = Field(default=3600, ge=1, le=30 * 24 * 3600, description="Lifetime of a cache entry [s].")
    cache_quantum: float = Field(
        default=0.05, gt=0.0, le=10.0,
        description="Quantisation step of the cache key, in normalised-feature units (feature std): "
                    "states in the same cell share one cached retrieval.")
    cache_prefix: str = Field(default="highwayllm", min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.:-]+$",
                              description="Prefix of every cache key (one namespace per deployment).")
    redis_timeout_s: float = Field(default=0.05, gt=0.0, le=5.0,
                                   description="Connect and socket timeout of every Redis call [s].")
    redis_retry_s: float = Field(default=2.0, ge=0.0, le=600.0,
                                 description="After a Redis failure, bypass the cache this long before retrying [s].")

    # --- LLM layer --------------------------------------------------------------------
    llm_backend: Literal["local", "openai", "none"] = Field(
        default="local", description="local = llama.cpp in-process; openai = an OpenAI-compatible server; "
                                     "none = the deterministic retrieval planner only.")
    llm_model_path: Path | None = Field(default=None,
                                        description="GGUF of the local backend; None = SmolLM2-135M-Instruct.")
    llm_adapter: bool = Field(
        default=True, description="Local backend: serve the fine-tuned model (the base + the LoRA adapter "
                                  "llm_lora_path); false = the base model alone.")
    llm_lora_path: Path | None = Field(
        default=None, description="GGUF LoRA adapter of the fine-tuned local model; None = the shipped one "
                                  "(service/llm/adapters/smollm2-135m-highway-lora.gguf).")
    llm_judge_adapter: bool = Field(
        default=True, description="Local fine-tuned backend: /safety-check is answered by the judge adapter "
                                  "(llm_judge_lora_path) in its own context; false = by the planner's adapter.")
    llm_judge_lora_path: Path | None = Field(
        default=None, description="GGUF LoRA adapter of the safety judge; None = the shipped one "
                                  "(service/llm/adapters/smollm2-135m-highway-judge-lora.gguf), when present.")
    llm_lora_merge: MergeWeights = Field(
        default="q8_0", description="How the planner's adapter is applied: merged into the base and requantised "
                                    "(q8_0, iq4_nl or f16, built once into HIGHWAYLLM_MODEL_CACHE or "
                                    "~/.cache/highwayllm), or off = at run time on the base's Q4_1 weights (slower).")
    llm_judge_merge: MergeWeights = Field(
        default="iq4_nl", description="The same for the judge's adapter: iq4_nl (default; the fastest weights "
                                      "that keep its held-out scores), q8_0, f16 or off.")
    model_cache: Path | None = Field(
        default=None, description="Folder of the merged fine-tuned model (built on first start); None = "
                                  "$XDG_CACHE_HOME/highwayllm or ~/.cache/highwayllm.")
    llm_prompt_style: PromptStyle | None = Field(
        default=None, description="Prompt style (service.llm.prompt_styles); None = the LoRA adapter's own "
                                  "(its JSON card), else paper.")
    safety_gap_rule: bool = Field(
        default=True, description="/safety-check: a failed deterministic gap acceptance vetoes a lane change the "
                                  "LLM agreed with (true), or the LLM's verdict alone decides (false, the paper's "
                                  "rule). Without an LLM gap acceptance always decides.")
    safety_abort: bool = Field(
        default=True, description="/safety-check: a lane change under way whose target lane fails gap acceptance "
                                  "again is aborted (the answer is the opposite action), without the LLM; false = "
                                  "a started change always goes on.")
    safety_abort_way_back: bool = Field(
        default=False, description="/safety-check: that abort runs only when the way back into the ego's lane "
                                   "passes gap acceptance too, else the change goes on; false = the abort runs "
                                   "whatever the ego's lane holds.")
    safety_abort_return: AbortReturn = Field(
        default="always", description="/safety-check: what the abort does to an abort's return (the observation's "
                                      "lanes.returning) whose lane fails gap acceptance: always = abort it again, "
                                      "way-back = only when the lane it called off passes now, never = the return "
                                      "runs to its end.")
    safety_check_return: bool = Field(
        default=True, description="/safety-check: the RL's own abort of a lane change under way (the opposite "
                                  "action) runs only when the way back into the ego's lane passes gap acceptance "
                                  "or the target lane fails it too, else the change goes on; false = the RL's "
                                  "abort always runs.")
    safety_prediction: bool = Field(
        default=True, description="/safety-check: gap acceptance predicts the next 5 s of the lane change "
                                  "(service.prediction): the new follower must not have to brake harder than "
                                  "4 m/s², no TTC under 1.5 s; false = instantaneous headway / TTC thresholds "
                                  "instead (the rule before the prediction).")
    safety_phantom: bool = Field(
        default=True, description="/safety-check: when the observation says the sensors see less far back than "
                                  "the radar's range (visible_behind_m) and no new follower is in view, the "
                                  "prediction assumes one just out of view at the lane's speed (the faster of "
                                  "the ego's and the target lane leader's); false = an unseen rear counts as empty.")
    safety_judge_min_p_safe: float = Field(
        default=JUDGE_MIN_P_SAFE, ge=0.0, lt=1.0,
        description="/safety-check: a judge's safe verdict counts only when its probability of safe at the "
                    "verdict is at least this (the shipped judge's operating point, chosen on the training "
                    "recordings, scripts/judge_operating_point.py); 0 = the greedy verdict. A backend that "
                    "reports no probabilities keeps the greedy verdict and says so in the reason.")
    llm_threads: int = Field(default=2, ge=1, le=64,
                             description="llama.cpp threads (2: measured fastest on 2 cores, bench/llm.py).")
    llm_ctx: int = Field(default=2048, ge=256, le=131072, description="llama.cpp context length [tokens].")
    llm_seed: int = Field(default=0, ge=0, description="Sampling seed.")
    llm_timeout_s: float = Field(default=2.5, gt=0.0, le=120.0, description="Deadline of every LLM call [s].")
    llm_relative_positions: bool | None = Field(
        default=None, description="Prompt with positions relative to the ego; None = the backend's default.")
    openai_base_url: str | None = Field(default=None, description="Base URL of the OpenAI-compatible server.")
    openai_model: str | None = Field(default=None, description="Model name on the OpenAI-compatible server.")
    openai_api_key: SecretStr | None = Field(default=None, description="API key of the OpenAI-compatible server.")

    # --- planning ---------------------------------------------------------------------
    plan_step_s: float | None = Field(
        default=None, gt=0.0, le=10.0,
        description="Spacing of the waypoints [s]; None = the knowledge base's plan step (they must agree).")

    # --- HTTP / security ----------------------------------------------------------------
    host: str = Field(default="127.0.0.1", description="Address `highwayllm serve` binds.")
    port: int = Field(default=8000, ge=1, le=65535, description="Port `highwayllm serve` binds.")
    api_key: SecretStr | None = Field(
        default=None, description="When set, planning endpoints need header X-API-Key with this value.")
    max_body_bytes: int = Field(default=64 * 1024, ge=1024, le=16 * 1024 * 1024,
                                description="Largest request body accepted [bytes]; larger gets 413.")
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Origins allowed by CORS (comma-separated in the env); empty = CORS off.")

    # --- concurrency ------------------------------------------------------------------------
    worker_threads: int = Field(default=2, ge=1, le=64,
                                description="Threads of the bounded pool that runs torch / FAISS / llama.cpp.")
    llm_workers: int = Field(default=1, ge=1, le=64,
                             description="Threads for LLM calls, apart from the retrieval pool (the local backend "
                                         "generates one answer at a time anyway).")
    llm_deadline_margin_s: float = Field(
        default=0.5, ge=0.0, le=60.0,
        description="The service waits llm_timeout_s plus this for LLM work, then answers with the fallback "
                    "(failed check llm_deadline) [s].")
    max_queued: int = Field(default=64, ge=0, le=100000,
                            description="Jobs that may wait for a worker thread; past that, 503 overloaded.")
    policy_inline: bool = Field(
        default=True,
        description="Evaluate the DQN on the event loop: the shipped policy is a numpy forward of ~20 us, "
                    "cheaper than the hop to a worker thread (50 us idle, ~1 ms on a loaded machine). "
                    "Set false for a heavy policy.")
    torch_threads: int = Field(default=1, ge=1, le=64, description="torch intra-op threads.")
    faiss_threads: int = Field(default=1, ge=1, le=64, description="FAISS OpenMP threads.")

    # --- connections (highwayllm serve; service.protocol) -----------------------------------
    max_header_bytes: int = Field(
        default=16 * 1024, ge=1024, le=1024 * 1024,
        description="Largest request head (request line + headers) accepted [bytes]; larger gets 431 and the "
                    "connection is closed, before the rest is read.")
    max_headers: int = Field(default=64, ge=8, le=1000,
                             description="Most request headers accepted; more gets 431.")
    header_timeout_s: float = Field(
        default=10.0, gt=0.0, le=600.0,
        description="A request head must arrive within this after it begins, else 408 and close [s].")
    body_timeout_s: float = Field(
        default=10.0, gt=0.0, le=600.0,
        description="A request body must arrive within this after its head, else 408 and close [s].")
    idle_timeout_s: float = Field(
        default=5.0, gt=0.0, le=3600.0,
        description="A connection with no request in progress (just opened, or kept alive after a response) "
                    "is closed after this [s].")

    @field_validator("cors_origins", mode="before")
    @classmethod
    def _split_origins(cls, value: object) -> object:
        if isinstance(value, str):
            return [o.strip() for o in value.split(",") if o.strip()]
        return value

    @field_validator("cors_origins")
    @classmethod
    def _check_origins(cls, value: list[str]) -> list[str]:
        for origin in value:
            if origin != "*" and urlsplit(origin).scheme not in ("http", "https"):
                raise ValueError(f"CORS origin {origin!r} must be '*' or start with http:// or https://")
        return value

    @field_validator("redis_url")
    @classmethod
    def _check_redis_url(cls, value: str) -> str:
        parts = urlsplit(value)
        shown = redact_url(value)  # error messages never echo a password
        if parts.scheme == "unix":
            if not parts.path:
                raise ValueError(f"redis_url {shown!r}: a unix:// URL needs a socket path")
            return value
        if parts.scheme not in ("redis", "rediss"):
            raise ValueError(f"redis_url {shown!r} must start with redis://, rediss:// or unix://")
        try:
            _ = parts.port  # raises ValueError for a non-numeric or out-of-range port
        except ValueError as exc:
            raise ValueError(f"redis_url {shown!r} has a bad port") from exc
        if not parts.hostname:
            raise ValueError(f"redis_url {shown!r} has no host")
        return value

    @field_validator("openai_base_url")
    @classmethod
    def _check_openai_url(cls, value: str | None) -> str | None:
        if value is None:
            return None
        parts = urlsplit(value)
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise ValueError(
                f"openai_base_url {redact_url(value)!r} must be an http:// or https:// URL with a host")
        return value

    @model_validator(mode="after")
    def _check_backend(self) -> Settings:
        if self.llm_backend == "openai" and not (self.openai_base_url and self.openai_model):
            raise ValueError("llm_backend 'openai' needs HIGHWAYLLM_OPENAI_BASE_URL and HIGHWAYLLM_OPENAI_MODEL")
        if self.llm_lora_path is not None and self.llm_backend != "local":
            raise ValueError(f"HIGHWAYLLM_LLM_LORA_PATH needs HIGHWAYLLM_LLM_BACKEND=local, not {self.llm_backend!r}")
        if self.llm_lora_path is not None and not self.llm_adapter:
            raise ValueError("HIGHWAYLLM_LLM_LORA_PATH is set but HIGHWAYLLM_LLM_ADAPTER is false: choose one")
        if self.llm_judge_lora_path is not None and not (self.llm_adapter and self.llm_judge_adapter
                                                          and self.llm_backend == "local"):
            raise ValueError("HIGHWAYLLM_LLM_JUDGE_LORA_PATH needs HIGHWAYLLM_LLM_BACKEND=local and "
                             "HIGHWAYLLM_LLM_ADAPTER and HIGHWAYLLM_LLM_JUDGE_ADAPTER true")
        return self

    def llm_config(self) -> LLMConfig:
        """The LLM layer's configuration: every ``LLM_SETTINGS`` field from its setting."""
        values: dict[str, Any] = {f: getattr(self, name) for f, name in LLM_SETTINGS.items()}
        values["openai_api_key"] = self.openai_api_key.get_secret_value() if self.openai_api_key else None
        values["use_adapter"] = self.llm_adapter and self.llm_backend == "local"  # only local models have one
        return LLMConfig(**values)

    def cache_config(self) -> CacheConfig:
        """The retrieval cache's configuration: every ``CACHE_SETTINGS`` field from its setting."""
        from service.cache import CacheConfig  # service.cache imports this module (redact_url)

        return CacheConfig(**{f: getattr(self, name) for f, name in CACHE_SETTINGS.items()})

    @property
    def llm_deadline_s(self) -> float:
        """How long a route waits for LLM work before the fallback answers [s]."""
        return self.llm_timeout_s + self.llm_deadline_margin_s

    def check_artifacts(self) -> None:
        """Fail fast, naming the path and the command that builds it, when an artefact is missing."""
        if not self.kb_dir.is_dir():
            raise FileNotFoundError(
                f"knowledge base not found at {self.kb_dir} (HIGHWAYLLM_KB_DIR): build it with "
                f"`{KB_BUILD_COMMAND} --out {self.kb_dir}`")
        if self.policy_checkpoint is not None and not self.policy_checkpoint.is_file():
            raise FileNotFoundError(
                f"policy checkpoint not found at {self.policy_checkpoint} (HIGHWAYLLM_POLICY_CHECKPOINT): "
                f"train one with `{POLICY_TRAIN_COMMAND}` or unset the variable to use the shipped one")
        if self.llm_model_path is not None and not self.llm_model_path.is_file():
            raise FileNotFoundError(f"GGUF model not found at {self.llm_model_path} (HIGHWAYLLM_LLM_MODEL_PATH)")
        if self.llm_lora_path is not None and not self.llm_lora_path.is_file():
            raise FileNotFoundError(f"LoRA adapter not found at {self.llm_lora_path} (HIGHWAYLLM_LLM_LORA_PATH)")


#: ``LLMConfig`` field -> the setting (``HIGHWAYLLM_<SETTING>``) it comes from: the one place where
#: the service's environment becomes the LLM layer's configuration.  ``openai_api_key`` and
#: ``use_adapter`` are derived (a secret; no adapter but for local models); ``LLM_DEFAULTS`` keep
#: ``LLMConfig``'s values.  tests/service/test_settings.py checks that every field is one of the three.
LLM_SETTINGS: dict[str, str] = {
    "backend": "llm_backend", "model_path": "llm_model_path", "n_threads": "llm_threads", "n_ctx": "llm_ctx",
    "seed": "llm_seed", "openai_base_url": "openai_base_url", "openai_model": "openai_model",
    "timeout_s": "llm_timeout_s", "relative_positions": "llm_relative_positions", "lora_path": "llm_lora_path",
    "use_judge_adapter": "llm_judge_adapter", "judge_lora_path": "llm_judge_lora_path",
    "lora_merge": "llm_lora_merge", "judge_merge": "llm_judge_merge", "model_cache_dir": "model_cache",
    "prompt_style": "llm_prompt_style",
}
LLM_DERIVED: tuple[str, ...] = ("openai_api_key", "use_adapter")
#: Not settings: token budgets sized to the answer grammars, greedy decoding (reproducible answers),
#: llama.cpp's extra buffers on unless the CPU advertises AMX (``LLMConfig``'s comments say why).
LLM_DEFAULTS: tuple[str, ...] = ("max_tokens_plan", "max_tokens_safety", "temperature", "extra_buffers")
#: ``CacheConfig`` field -> its setting (every field is one).
CACHE_SETTINGS: dict[str, str] = {
    "url": "redis_url", "enabled": "cache_enabled", "ttl_s": "cache_ttl_s", "quantum": "cache_quantum",
    "prefix": "cache_prefix", "timeout_s": "redis_timeout_s", "retry_s": "redis_retry_s",
}


def redact_url(url: str) -> str:
    """``url`` with its password (``redis://user:PW@host`` or ``?password=PW``) replaced by ``***``, for logs."""
    parts = urlsplit(url)
    if parts.password is not None:
        host = parts.netloc.rsplit("@", 1)[1]
        url = url.replace(parts.netloc, f"{parts.username or ''}:***@{host}", 1)
    return re.sub(r"([?&]password=)[^&#]*", r"\1***", url)


def env_var_names() -> tuple[str, ...]:
    """Every environment variable the settings read, e.g. ``HIGHWAYLLM_REDIS_URL``."""
    return tuple(f"{ENV_PREFIX}{name.upper()}" for name in Settings.model_fields)


def describe_validation_error(exc: ValidationError) -> str:
    """One line per bad setting, naming its environment variable and the reason."""
    lines = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"])
        where = f"{ENV_PREFIX}{loc.upper()}" if loc else "settings"
        msg = str(err["msg"]).removeprefix("Value error, ")
        lines.append(f"{where}: {msg}")
    return "; ".join(lines)


def unknown_env_vars(environ: dict[str, str] | None = None) -> list[str]:
    """``HIGHWAYLLM_*`` variables that no setting reads (typos), each with the closest real name."""
    env = os.environ if environ is None else environ
    known = set(env_var_names())
    out = []
    for name in sorted(n for n in env if n.upper().startswith(ENV_PREFIX) and n.upper() not in known):
        if name.upper() in _NOT_SETTINGS:
            continue
        close = difflib.get_close_matches(name.upper(), known, n=1)
        out.append(f"{name} (did you mean {close[0]}?)" if close else name)
    return out


#: HIGHWAYLLM_* variables read by the project's scripts, not by the service.
_NOT_SETTINGS = frozenset({"HIGHWAYLLM_NO_INSTALL"})


def load_settings(**overrides: Any) -> Settings:
    """Build the settings from the environment (plus overrides), raising ValueError with a clear message.

    Unknown ``HIGHWAYLLM_*`` variables are logged as a warning (a typo would otherwise
    leave a setting at its default without a word).
    """
    for name in unknown_env_vars():
        log.warning("ignoring %s: not a setting of the service", name)
    try:
        return Settings(**overrides)
    except ValidationError as exc:
        raise ValueError(f"invalid settings: {describe_validation_error(exc)}") from exc
