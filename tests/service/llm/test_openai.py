"""The openai backend: request shape, mode fallback and failures (fake servers), then a REAL server.

The real server is llama-cpp-python's OpenAI-compatible server serving the same GGUF
(``python -m service.llm.llama_server``, which runs ``llama_cpp.server`` with the
project's load settings), started on loopback for this module and killed at the end.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import replace
from http.server import BaseHTTPRequestHandler, HTTPServer

import httpx
import pytest

from client.models import Action, PlanSource
from service.llm import LLMConfig, LLMTask, LLMTimeoutError, LLMUnavailableError, create_backend, resolve_prompt
from service.llm.local import default_model_path
from service.llm.openai import OpenAIBackend
from service.llm.prompts import safety_messages
from service.planner import CHECKS, PlannerConfig, plan_trajectory
from service.safety import safety_check
from tests.service.llm.helpers import neighbour, obs, plan_json

CFG = PlannerConfig()


def config(url: str = "http://llm.test/v1", **kw: object) -> LLMConfig:
    return LLMConfig(backend="openai", openai_base_url=url, openai_model="m", openai_api_key="k", **kw)


def tool_response(arguments: str, name: str = "predict_next_states", finish: str = "tool_calls") -> dict:
    return {"model": "m", "usage": {"prompt_tokens": 50, "completion_tokens": 9},
            "choices": [{"finish_reason": finish, "message": {"role": "assistant", "content": None, "tool_calls": [
                {"id": "c", "type": "function", "function": {"name": name, "arguments": arguments}}]}}]}


def backend_with(handler) -> tuple[OpenAIBackend, list[dict]]:
    seen: list[dict] = []

    def wrapped(request: httpx.Request) -> httpx.Response:
        body = json.loads(request.content)
        seen.append({"path": request.url.path, "auth": request.headers.get("authorization"), "body": body})
        return handler(body)
    return OpenAIBackend(config(), transport=httpx.MockTransport(wrapped)), seen


def test_forced_tool_call_is_requested_and_parsed():
    o = obs()
    args = plan_json(o, (30.0, 60.0, 90.0), (0.0, 0.0, 0.0), relative=True, reason="keep")
    backend, seen = backend_with(lambda body: httpx.Response(200, json=tool_response(args)))
    out = plan_trajectory(o, Action.LK, [neighbour(Action.LK)], backend, CFG)
    assert out.source is PlanSource.LLM and out.reason == "keep" and backend.tool_call_answers == 1
    assert out.llm is not None and (out.llm.prompt_tokens, out.llm.completion_tokens) == (50, 9)
    req = seen[0]
    assert req["path"] == "/v1/chat/completions" and req["auth"] == "Bearer k"
    assert req["body"]["tool_choice"] == {"type": "function", "function": {"name": "predict_next_states"}}
    assert req["body"]["tools"][0]["function"]["parameters"]["required"][0] == "t1_x"
    assert resolve_prompt(config()).relative_positions is True  # the default frame
    assert "x position 0.0" in req["body"]["messages"][1]["content"]
    assert [w.x_m for w in out.waypoints] == [150.0, 180.0, 210.0]  # converted back to the road frame


def test_absolute_positions_setting():
    o = obs()
    args = plan_json(o, (30.0, 60.0, 90.0), (0.0, 0.0, 0.0), relative=False)
    seen: list[dict] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(json.loads(request.content))
        return httpx.Response(200, json=tool_response(args))
    cfg = config(relative_positions=False)
    backend = OpenAIBackend(cfg, transport=httpx.MockTransport(handler))
    out = plan_trajectory(o, Action.LK, [], backend, replace(CFG, prompt=resolve_prompt(cfg)))
    assert out.source is PlanSource.LLM and [w.x_m for w in out.waypoints] == [150.0, 180.0, 210.0]
    assert "x position 120.0" in seen[0]["messages"][1]["content"]


def test_server_without_tools_falls_back_to_json_schema_then_remembers():
    def handler(body):
        if "tools" in body:
            return httpx.Response(400, json={"error": {"message": "tools are not supported by this model"}})
        return httpx.Response(200, json={"model": "m", "usage": {}, "choices": [{"finish_reason": "stop",
                              "message": {"role": "assistant", "content": '{"action": "LLC", "reason": "r"}'}}]})
    backend, seen = backend_with(handler)
    out = safety_check(obs(), Action.LLC, backend, CFG)
    assert out.llm_action is Action.LLC and backend.mode == "json_schema"
    assert seen[1]["body"]["response_format"]["type"] == "json_schema"
    safety_check(obs(), Action.LLC, backend, CFG)
    assert len(seen) == 3 and "tools" not in seen[2]["body"]  # no second try of the tools mode


@pytest.mark.parametrize("response, check", [
    (httpx.Response(200, json=tool_response("not json at all")), "schema"),
    (httpx.Response(200, json=tool_response('{"t1_x": 1}')), "schema"),
    (httpx.Response(200, json=tool_response("{}", name="something_else")), "schema"),
    (httpx.Response(200, json=tool_response('{"t1_x": 1', finish="length")), "schema"),
    (httpx.Response(200, json={"choices": []}), "schema"),
    (httpx.Response(200, text="<html>"), "schema"),
    (httpx.Response(500, text="internal error"), "llm_unavailable"),
    (httpx.Response(401, json={"error": "bad key"}), "llm_unavailable"),
])
def test_bad_answers_produce_the_named_fallback(response, check):
    backend, _ = backend_with(lambda body: response)
    out = plan_trajectory(obs(), Action.LLC, [], backend, CFG)
    assert out.source is PlanSource.FALLBACK and out.validation.failed_checks == [check]
    assert check in out.reason and len(out.waypoints) == 3


def test_transport_timeout_is_llm_timeout():
    def handler(body):
        raise httpx.ReadTimeout("slow")
    backend, _ = backend_with(handler)
    out = safety_check(obs(), Action.RLC, backend, CFG)
    assert out.failed_checks == ("llm_timeout",) and out.executed_action is Action.LK


class _SlowHandler(BaseHTTPRequestHandler):
    delay_s = 1.0

    def do_POST(self) -> None:  # noqa: N802 (http.server API)
        time.sleep(self.delay_s)
        body = json.dumps(tool_response('{"action": "LK", "reason": "late"}', name="choose_action")).encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args: object) -> None:
        return None


def test_real_slow_server_hits_the_deadline():
    server = HTTPServer(("127.0.0.1", 0), _SlowHandler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        backend = create_backend(config(f"http://127.0.0.1:{server.server_port}/v1", timeout_s=0.2))
        t0 = time.perf_counter()
        with pytest.raises(LLMTimeoutError):
            backend.generate(LLMTask.SAFETY, safety_messages(obs()))
        assert time.perf_counter() - t0 < 0.9  # bounded by the deadline, not the server
        out = plan_trajectory(obs(), Action.LK, [], backend, CFG)
        assert out.validation.failed_checks == ["llm_timeout"]
        backend.close()
    finally:
        server.shutdown()
        server.server_close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_server_gone_is_llm_unavailable():
    backend = create_backend(config(f"http://127.0.0.1:{_free_port()}/v1"))
    assert backend.healthy() is False
    with pytest.raises(LLMUnavailableError):
        backend.generate(LLMTask.SAFETY, safety_messages(obs()))


# --- the real llama-cpp-python server ---------------------------------------------------------

def _serve(tmp_path_factory: pytest.TempPathFactory, model_args: list[str]) -> Iterator[str]:
    port = _free_port()
    log_path = tmp_path_factory.mktemp("llama_server") / "server.log"  # a file: a full pipe would block it
    cmd = [sys.executable, "-m", "service.llm.llama_server", *model_args,
           "--host", "127.0.0.1", "--port", str(port), "--n_threads", "1", "--n_threads_batch", "1",
           "--n_ctx", "2048", "--model_alias", "smollm2", "--verbose", "False"]
    log_file = log_path.open("wb")
    proc = subprocess.Popen(cmd, stdout=log_file, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}/v1"
    try:
        deadline = time.monotonic() + 150  # the tuned model is merged on first use (~10 s)
        while True:
            if proc.poll() is not None:
                pytest.fail(f"llama_cpp.server exited with {proc.returncode}: {log_path.read_text()[-2000:]}")
            try:
                if httpx.get(f"{url}/models", timeout=1.0).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                pytest.fail("llama_cpp.server did not answer /v1/models within 150 s")
            time.sleep(0.5)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log_file.close()


@pytest.fixture(scope="module")
def llama_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """llama_cpp.server with the base model."""
    yield from _serve(tmp_path_factory, ["--model", str(default_model_path())])


@pytest.fixture(scope="module")
def tuned_llama_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """llama_cpp.server with its default model: the fine-tuned one, merged (service.llm.llama_server)."""
    yield from _serve(tmp_path_factory, [])


@pytest.mark.llm
@pytest.mark.slow
def test_real_server_forced_tool_call_plan(llama_server):
    backend = create_backend(LLMConfig(backend="openai", openai_base_url=llama_server, openai_model="smollm2",
                                       timeout_s=90.0))
    assert backend.healthy()
    out = plan_trajectory(obs(), Action.LLC, [neighbour(Action.LLC, dy=-3.4)], backend, CFG)
    assert backend.mode == "tools"  # llama.cpp's server honours the forced tool call ...
    assert backend.tool_call_answers == 1  # ... and answers with tool_calls, not content
    assert not {"schema", "llm_timeout", "llm_unavailable"} & set(out.validation.failed_checks)
    assert set(out.validation.failed_checks) <= set(CHECKS)
    assert out.llm is not None and out.llm.prompt_tokens > 100 and out.llm.completion_tokens > 10


@pytest.mark.llm
@pytest.mark.slow
def test_real_server_safety_check(llama_server):
    backend = create_backend(LLMConfig(backend="openai", openai_base_url=llama_server, openai_model="smollm2",
                                       timeout_s=90.0))
    out = safety_check(obs(), Action.RLC, backend, CFG)
    assert out.source is PlanSource.LLM and out.llm_action in set(Action)
    assert backend.mode == "tools" and backend.tool_call_answers == 1
    assert out.executed_action is (Action.RLC if out.llm_action is Action.RLC else Action.LK)


@pytest.mark.llm
@pytest.mark.slow
def test_real_server_plans_with_the_tuned_model_and_the_decimetre_format(tuned_llama_server):
    """The OpenAI-compatible backend sends the tuned model the fast prompt and gets the decimetre
    answer back as a forced tool call (the JSON schema of service.llm.schema.PLAN_DM)."""
    llm_cfg = LLMConfig(backend="openai", openai_base_url=tuned_llama_server, openai_model="smollm2",
                        timeout_s=90.0, prompt_style="fast")
    backend = create_backend(llm_cfg)
    out = plan_trajectory(obs(), Action.LLC, [neighbour(Action.LLC, dy=-3.4)], backend,
                          replace(CFG, prompt=resolve_prompt(llm_cfg)))
    assert backend.mode == "tools" and backend.tool_call_answers == 1
    assert out.source is PlanSource.LLM, out.validation.failed_checks
    assert out.llm is not None and out.llm.prompt_style == "fast"
    assert out.reason.startswith("LLC:"), out.reason  # the trained reason format
