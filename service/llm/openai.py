"""Backend ``openai``: any OpenAI-compatible server (OpenAI, vLLM, Ollama, llama.cpp's server).

The answer is requested through tool calling with the function forced
(``tool_choice = {"type": "function", "function": {"name": ...}}``).  A server that
answers that it has no tools (HTTP 400/404/422/501 naming tools or tool_choice) is
asked again with ``response_format`` ``json_schema`` (OpenAI's structured outputs),
then ``json_object`` with a ``schema`` (llama.cpp's server); the first mode that
works is remembered for the backend's lifetime.

Every request carries the per-request deadline as its httpx timeout, and the whole
call (including a mode retry) is bounded by the same deadline.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from typing import Any

import httpx

from service.llm.base import (
    ChatMessage,
    LLMMalformedError,
    LLMReply,
    LLMTask,
    LLMTimeoutError,
    LLMUnavailableError,
)
from service.llm.config import LLMConfig
from service.llm.schema import DEFAULT_FORMATS, AnswerFormat

log = logging.getLogger(__name__)

#: Ways of asking for structured output, most preferred first.
MODES: tuple[str, ...] = ("tools", "json_schema", "json_object")
_UNSUPPORTED_STATUS = {400, 404, 422, 501}
_UNSUPPORTED_WORDS = ("tool", "function", "response_format", "json_schema", "not supported", "unsupported")


class OpenAIBackend:
    """An OpenAI-compatible ``/chat/completions`` endpoint (module docstring)."""

    name = "openai"

    def __init__(self, cfg: LLMConfig, transport: httpx.BaseTransport | None = None) -> None:
        if not cfg.openai_base_url or not cfg.openai_model:
            raise ValueError("backend 'openai' needs openai_base_url and openai_model")
        self.cfg = cfg
        self.model = cfg.openai_model
        headers = {"Authorization": f"Bearer {cfg.openai_api_key}"} if cfg.openai_api_key else {}
        self._client = httpx.Client(base_url=cfg.openai_base_url.rstrip("/") + "/", headers=headers,
                                    timeout=cfg.timeout_s, transport=transport)
        self._mode_index = 0
        self._mode_lock = threading.Lock()
        self._max_tokens = {LLMTask.PLAN: cfg.max_tokens_plan, LLMTask.SAFETY: cfg.max_tokens_safety}
        self.tool_call_answers = 0  # answers that came back as a tool call (vs JSON content)

    @property
    def mode(self) -> str:
        """The structured-output mode in use ("tools", "json_schema" or "json_object")."""
        return MODES[self._mode_index]

    def _body(self, task: LLMTask, messages: list[ChatMessage], mode: str, fmt: AnswerFormat) -> dict[str, Any]:
        tool = fmt.tool
        fn = tool["function"]
        body: dict[str, Any] = {"model": self.model, "messages": messages, "temperature": self.cfg.temperature,
                                "max_tokens": self._max_tokens[task], "seed": self.cfg.seed}
        if mode == "tools":
            body["tools"] = [tool]
            body["tool_choice"] = {"type": "function", "function": {"name": fn["name"]}}
        elif mode == "json_schema":
            body["response_format"] = {"type": "json_schema", "json_schema": {
                "name": fn["name"], "schema": fn["parameters"], "strict": True}}
        else:
            body["response_format"] = {"type": "json_object", "schema": fn["parameters"]}
        return body

    @staticmethod
    def _unsupported(resp: httpx.Response) -> bool:
        if resp.status_code not in _UNSUPPORTED_STATUS:
            return False
        text = resp.text.lower()
        return any(w in text for w in _UNSUPPORTED_WORDS)

    def _extract(self, payload: Any, mode: str, fmt: AnswerFormat) -> str:
        try:
            message = payload["choices"][0]["message"]
        except (KeyError, IndexError, TypeError) as exc:
            raise LLMMalformedError(f"response has no choices[0].message: {str(payload)[:200]}") from exc
        if mode == "tools":
            calls = message.get("tool_calls") or []
            if calls:
                fn = calls[0].get("function") or {}
                if fn.get("name") != fmt.function_name:
                    raise LLMMalformedError(f"the server called {fn.get('name')!r}, not {fmt.function_name!r}")
                args = fn.get("arguments")
                self.tool_call_answers += 1
                return args if isinstance(args, str) else json.dumps(args)
            # Some servers put the forced call's arguments in the content instead.
        content = message.get("content")
        if not isinstance(content, str) or not content.strip():
            raise LLMMalformedError(f"response carries neither a tool call nor content (mode {mode})")
        return content

    def generate(self, task: LLMTask, messages: list[ChatMessage], timeout_s: float | None = None,
                 answer: AnswerFormat | None = None) -> LLMReply:
        fmt = answer or DEFAULT_FORMATS[task]
        if fmt.task is not task:
            raise ValueError(f"answer format {fmt.name!r} is for task {fmt.task.value!r}, not {task.value!r}")
        timeout = self.cfg.timeout_s if timeout_s is None else timeout_s
        t0 = time.monotonic()
        while True:
            mode_index = self._mode_index
            mode = MODES[mode_index]
            remaining = timeout - (time.monotonic() - t0)
            if remaining <= 0:
                raise LLMTimeoutError(f"no answer within the {timeout:g} s deadline")
            try:
                resp = self._client.post("chat/completions", json=self._body(task, messages, mode, fmt),
                                         timeout=remaining)
            except httpx.TimeoutException as exc:
                raise LLMTimeoutError(f"no answer within the {timeout:g} s deadline ({type(exc).__name__})") from exc
            except httpx.HTTPError as exc:
                raise LLMUnavailableError(f"cannot reach {self.cfg.openai_base_url}: {exc}") from exc
            if self._unsupported(resp) and mode_index + 1 < len(MODES):
                with self._mode_lock:
                    if self._mode_index == mode_index:
                        self._mode_index += 1
                log.warning("openai backend: the server refused mode %r (%s); switching to %r", mode,
                            resp.status_code, MODES[self._mode_index])
                continue
            break
        elapsed = time.monotonic() - t0
        if resp.status_code != 200:
            raise LLMUnavailableError(f"server answered HTTP {resp.status_code}: {resp.text[:200]}")
        try:
            payload = resp.json()
        except ValueError as exc:
            raise LLMMalformedError(f"response is not JSON: {resp.text[:200]}") from exc
        usage = (payload.get("usage") or {}) if isinstance(payload, dict) else {}
        reply = LLMReply(text="", model=str(payload.get("model") or self.model) if isinstance(payload, dict)
                         else self.model, prompt_tokens=int(usage.get("prompt_tokens") or 0),
                         completion_tokens=int(usage.get("completion_tokens") or 0), elapsed_ms=elapsed * 1e3)
        try:
            text = self._extract(payload, mode, fmt)
        except LLMMalformedError as exc:
            exc.reply = reply
            raise
        finish = (payload.get("choices") or [{}])[0].get("finish_reason")
        reply = LLMReply(text=text, model=reply.model, prompt_tokens=reply.prompt_tokens,
                         completion_tokens=reply.completion_tokens, elapsed_ms=reply.elapsed_ms)
        if finish == "length":
            raise LLMMalformedError(f"answer cut at max_tokens={self._max_tokens[task]}", reply)
        return reply

    def healthy(self) -> bool:
        """True when ``GET /models`` answers 200 within one second."""
        try:
            return self._client.get("models", timeout=1.0).status_code == 200
        except httpx.HTTPError:
            return False

    def close(self) -> None:
        self._client.close()
