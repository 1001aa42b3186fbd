"""Security checks on a real stack: API key, no leaks in error bodies or logs, body size limit.

The service (uvicorn subprocess, backend ``openai`` pointed at a fake LLM server, Redis
on 6379) runs with ``HIGHWAYLLM_API_KEY`` and ``HIGHWAYLLM_OPENAI_API_KEY`` set and its
log at INFO (access log on).  Checked:

* a missing and a wrong key get the same 401 (status, body and headers), whatever the
  wrong key looks like, and before the body is validated; the comparison in
  ``service/security.py`` is ``hmac.compare_digest`` (read from its source);
* no error body of the bad-input catalogue carries a traceback or an internal path;
* neither secret, nor a key a client sent, nor the prompt text appears in the log or in
  the open endpoints' answers;
* bodies of exactly ``max_body_bytes`` are read, one byte more is a 413;
* a Redis with a password, and one behind TLS (``rediss://``, a private CA named in the URL),
  serve the cache with the password kept out of the log.
"""

from __future__ import annotations

import ast
import json
import shutil
import subprocess
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import redis

from tests.reliability.conftest import (
    REDIS_6379_URL,
    ROOT,
    FakeLLMServer,
    PasswordRedis,
    ServiceProcess,
    assert_no_leak,
    free_port,
)
from tests.reliability.counts import count
from tests.reliability.test_bad_inputs import CATALOGUE, MAX_BODY_BYTES, send

pytestmark = [pytest.mark.slow, pytest.mark.redis]

API_KEY = f"svc-key-{uuid.uuid4().hex}"
OPENAI_KEY = f"sk-test-{uuid.uuid4().hex}"
PROTECTED = ("/decide", "/plan", "/safety-check")
#: Wrong keys of every shape: one character off, a prefix, longer, other case, empty, latin-1.
WRONG_KEYS: tuple[str, ...] = (API_KEY[:-1] + ("0" if API_KEY[-1] != "0" else "1"), API_KEY[:8], API_KEY + "x",
                               API_KEY.upper(), "", "k\xe9y", "x" * 4096)

Body = dict[str, Any]


@pytest.fixture(scope="module")
def service(llm_server: FakeLLMServer, kb_dir: Path,
            tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServiceProcess]:
    proc = ServiceProcess(tmp_path_factory.mktemp("security"), {
        "HIGHWAYLLM_KB_DIR": str(kb_dir), "HIGHWAYLLM_LLM_BACKEND": "openai",
        "HIGHWAYLLM_OPENAI_BASE_URL": llm_server.base_url, "HIGHWAYLLM_OPENAI_MODEL": "fake-llm",
        "HIGHWAYLLM_OPENAI_API_KEY": OPENAI_KEY, "HIGHWAYLLM_API_KEY": API_KEY,
        "HIGHWAYLLM_LLM_TIMEOUT_S": "1.0", "HIGHWAYLLM_REDIS_URL": REDIS_6379_URL,
        "HIGHWAYLLM_CACHE_PREFIX": f"security-{uuid.uuid4().hex[:8]}"}, access_log=True, log_level="info")
    proc.start()
    try:
        yield proc
    finally:
        proc.stop()


@pytest.fixture
def anon(service: ServiceProcess) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=service.url, timeout=10.0) as client:
        yield client


@pytest.fixture
def authed(service: ServiceProcess) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=service.url, timeout=10.0, headers={"X-API-Key": API_KEY}) as client:
        yield client


def _body(example_body: Body, path: str) -> Body:
    return {**example_body, **({"action": "LLC"} if path == "/plan" else {}),
            **({"proposed_action": "LLC"} if path == "/safety-check" else {})}


def _post(c: httpx.Client, path: str, body: Body, headers: dict[str, Any] | None = None) -> httpx.Response:
    count("security requests sent")
    return c.post(path, json=body, headers=headers)


def _fingerprint(r: httpx.Response) -> tuple[int, bytes, tuple[tuple[str, str], ...]]:
    """What a client can tell a 401 apart by: status, body and headers (the date excepted)."""
    return r.status_code, r.content, tuple(sorted((k, v) for k, v in r.headers.items() if k.lower() != "date"))


# --- API key -------------------------------------------------------------------------------------


@pytest.mark.parametrize("path", PROTECTED)
def test_missing_and_wrong_keys_get_the_same_401(anon: httpx.Client, example_body: Body, path: str) -> None:
    missing = _post(anon, path, _body(example_body, path))
    assert missing.status_code == 401, missing.text
    assert missing.json() == {"detail": "missing or invalid API key", "code": "unauthorized"}
    for key in WRONG_KEYS:
        # As bytes: httpx takes only ASCII str, and a raw latin-1 byte must not trip the server either.
        r = _post(anon, path, _body(example_body, path), headers={"X-API-Key": key.encode("latin-1")})
        assert _fingerprint(r) == _fingerprint(missing), (repr(key[:20]), r.status_code, r.text)
        assert key.strip() == "" or key not in r.text
    # Auth comes first: an invalid body without the key is a 401, not a 422 that describes the schema.
    count("security requests sent")
    r = anon.post(path, content=b'{"observation": NaN}', headers={"Content-Type": "application/json"})
    assert _fingerprint(r) == _fingerprint(missing), r.text


#: Bodies the service must not parse for an anonymous client: each got 422 or 400 before the key check.
UNPARSED_BODIES: dict[str, bytes] = {"invalid JSON": b'{"observation": ', "plain text": b"hello, planner",
                                     "nesting 20,000 deep": b"[" * 20_000 + b"]" * 20_000,
                                     "duplicate keys": b'{"observation": 1, "observation": 2}'}


@pytest.mark.parametrize("what", UNPARSED_BODIES)
def test_no_body_is_parsed_before_the_key_check(anon: httpx.Client, example_body: Body, what: str) -> None:
    missing = _post(anon, "/decide", example_body)
    count("security requests sent")
    r = anon.post("/decide", content=UNPARSED_BODIES[what], headers={"Content-Type": "application/json"})
    assert _fingerprint(r) == _fingerprint(missing), (what, r.status_code, r.text[:300])


@pytest.mark.parametrize("key", [None, API_KEY], ids=["anonymous", "with-key"])
def test_no_redirect_echoes_the_host_header(service: ServiceProcess, key: str | None, example_body: Body) -> None:
    headers = {"Host": "evil.example", **({"X-API-Key": key} if key else {})}
    with httpx.Client(base_url=service.url, timeout=10.0, follow_redirects=False) as c:
        for path in ("/decide/", "/plan/", "/safety-check//"):
            count("security requests sent")
            r = c.post(path, json=example_body, headers=headers)
            assert "evil.example" not in r.headers.get("location", ""), (path, r.status_code, r.headers)
            assert not 300 <= r.status_code < 400, (path, r.status_code, r.headers)
            assert r.status_code == (404 if key else 401), (path, r.status_code, r.text)


@pytest.mark.parametrize("path", PROTECTED)
def test_the_right_key_is_accepted(authed: httpx.Client, example_body: Body, path: str) -> None:
    r = _post(authed, path, _body(example_body, path))
    assert r.status_code == 200, r.text


@pytest.mark.parametrize("path", ["/healthz", "/readyz", "/metrics", "/openapi.json"])
def test_open_endpoints_need_no_key_and_show_no_secret(anon: httpx.Client, path: str) -> None:
    count("security requests sent")
    r = anon.get(path)
    assert r.status_code == 200, r.text
    assert API_KEY not in r.text and OPENAI_KEY not in r.text


def test_the_key_comparison_is_constant_time() -> None:
    """``require_api_key`` compares with hmac.compare_digest and never with == / != on the key."""
    tree = ast.parse((ROOT / "service" / "security.py").read_text())
    funcs = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)
             and n.name == "require_api_key"]
    assert len(funcs) == 1, "service/security.py must define require_api_key"
    calls = [n for n in ast.walk(funcs[0]) if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)
             and n.func.attr == "compare_digest" and isinstance(n.func.value, ast.Name) and n.func.value.id == "hmac"]
    assert calls, "require_api_key must compare keys with hmac.compare_digest"
    for node in ast.walk(funcs[0]):
        if isinstance(node, ast.Compare) and any(isinstance(op, ast.Eq | ast.NotEq) for op in node.ops):
            pytest.fail(f"require_api_key compares with == / != (line {node.lineno}): not constant-time")


# --- no leaks in error bodies --------------------------------------------------------------------------


def test_no_error_body_of_the_catalogue_leaks(authed: httpx.Client, anon: httpx.Client, example_body: Body) -> None:
    """The whole bad-input catalogue with the key (and every protected call without it): no trace, no path."""
    statuses = set()
    for item in CATALOGUE:
        r = send(authed, item, example_body)
        statuses.add(r.status_code)
        assert 400 <= r.status_code < 500, (item.name, r.status_code, r.text[:300])
        assert_no_leak(r.text)
        assert API_KEY not in r.text and OPENAI_KEY not in r.text
    assert {400, 404, 405, 413, 422} <= statuses, statuses


# --- body size limit ---------------------------------------------------------------------------------------


def _padded(example_body: Body, size: int) -> bytes:
    base = json.dumps({**example_body, "padding": ""}).encode()
    data = json.dumps({**example_body, "padding": "x" * (size - len(base))}).encode()
    assert len(data) == size
    return data


def test_body_limit_boundary(authed: httpx.Client, service: ServiceProcess, example_body: Body) -> None:
    at_limit = authed.post("/decide", content=_padded(example_body, MAX_BODY_BYTES),
                           headers={"Content-Type": "application/json"})
    count("security requests sent", 2)
    assert at_limit.status_code == 422 and at_limit.json()["detail"][0]["field"] == "padding", at_limit.text
    with httpx.Client(base_url=service.url, timeout=10.0, headers={"X-API-Key": API_KEY}) as one_off:
        over = one_off.post("/decide", content=_padded(example_body, MAX_BODY_BYTES + 1),
                            headers={"Content-Type": "application/json"})
    assert over.status_code == 413 and over.json()["code"] == "payload_too_large", over.text


# --- logs (last: reads what the whole module made the service log) ------------------------------------------


def test_logs_hold_no_secret_and_no_prompt(authed: httpx.Client, anon: httpx.Client, llm_server: FakeLLMServer,
                                           service: ServiceProcess, example_body: Body) -> None:
    # LLM traffic of every kind: answered, malformed, NaN, failing; each logs at INFO on failure.
    for mode in ("ok", "garbage", "nan", "wrong_schema", "http_500"):
        llm_server.mode = mode
        for path in ("/plan", "/safety-check"):
            assert _post(authed, path, _body(example_body, path)).status_code == 200
    llm_server.mode = "ok"
    for key in WRONG_KEYS[:3]:
        _post(anon, "/decide", example_body, headers={"X-API-Key": key.encode("latin-1")})
    assert llm_server.chat_requests >= 10
    # The openai key was in use (so its absence from the log means something).
    assert set(llm_server.auth_headers) == {f"Bearer {OPENAI_KEY}"}, set(llm_server.auth_headers)
    service.stop()  # flush and close the log
    log = service.log_text()
    assert "POST /plan" in log and "INFO" in log, log[-2000:]  # the log is really at INFO, access log on
    assert "plan: LLM failed" in log, log[-2000:]  # ... and the LLM failure paths did log
    for secret in (API_KEY, OPENAI_KEY, *[k for k in WRONG_KEYS[:3] if len(k) > 8]):
        assert secret not in log, f"a key appears in the service log: {secret[:12]}..."
    # No prompt: neither whole messages nor any 60-character piece of them.
    prompts = {m["content"] for body in llm_server.bodies for m in body.get("messages", [])
               if isinstance(m.get("content"), str) and len(m["content"]) >= 60}
    assert prompts, "the fake LLM saw no prompt"
    for text in prompts:
        for start in range(0, len(text) - 60, 60):
            piece = text[start:start + 60]
            assert piece not in log, f"prompt text in the log: {piece!r}"
    assert "Traceback" not in log, log[-3000:]


def test_redis_password_stays_out_of_the_log(kb_dir: Path, tmp_path: Path, example_body: Body) -> None:
    """A Redis URL with a password (``redis://:PW@host``) must not be logged as such, up or down."""
    password = f"redis-pw-{uuid.uuid4().hex}"
    server = PasswordRedis(tmp_path, password)
    server.start()
    proc = ServiceProcess(tmp_path, {"HIGHWAYLLM_KB_DIR": str(kb_dir), "HIGHWAYLLM_LLM_BACKEND": "none",
                                     "HIGHWAYLLM_REDIS_URL": server.url, "HIGHWAYLLM_REDIS_RETRY_S": "0.2",
                                     "HIGHWAYLLM_CACHE_PREFIX": "security-pw"}, log_level="info")
    try:
        proc.start()
        with httpx.Client(base_url=proc.url, timeout=10.0) as c:
            count("security requests sent", 3)
            assert c.get("/readyz").json()["parts"]["redis"] == "ok"  # the password works
            server.stop()  # the outage and the recovery are logged with the URL
            assert c.post("/plan", json=example_body).json()["cache"] == "bypass"
            server.start()
            time.sleep(0.3)  # /readyz waits out the retry window (0.2 s) before it tries Redis again
            assert c.get("/readyz").status_code == 200
    finally:
        proc.stop()
        server.stop()
    log = proc.log_text()
    assert "redis cache" in log and "unreachable" in log, log[-2000:]
    assert password not in log, "the Redis password appears in the service log"


def _tls_redis(workdir: Path, password: str) -> tuple[subprocess.Popen[bytes], int, Path]:
    """A redis-server that speaks only TLS (a self-signed certificate for 127.0.0.1) and needs
    ``password``; returns the process, its port and the certificate (the CA a client must trust)."""
    cert, key = workdir / "redis.crt", workdir / "redis.key"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
                    "-nodes", "-days", "1", "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1",
                    "-keyout", str(key), "-out", str(cert)], check=True, capture_output=True, timeout=30)
    port = free_port()
    binary = shutil.which("redis-server")
    assert binary is not None, "redis-server is not installed"
    proc = subprocess.Popen([binary, "--port", "0", "--tls-port", str(port), "--bind", "127.0.0.1",
                             "--tls-cert-file", str(cert), "--tls-key-file", str(key), "--tls-ca-cert-file", str(cert),
                             "--tls-auth-clients", "no", "--requirepass", password, "--save", "", "--appendonly", "no",
                             "--dir", str(workdir), "--logfile", str(workdir / "redis.log")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    client = redis.Redis(host="127.0.0.1", port=port, password=password, ssl=True, ssl_ca_certs=str(cert),
                         socket_timeout=0.5)
    deadline = time.monotonic() + 10.0
    while True:
        try:
            client.ping()
            break
        except redis.RedisError:
            if time.monotonic() > deadline or proc.poll() is not None:
                proc.kill()
                pytest.fail(f"TLS redis-server did not start: {(workdir / 'redis.log').read_text()[-2000:]}")
            time.sleep(0.05)
    client.close()
    return proc, port, cert


def test_redis_over_tls_with_a_password_serves_the_cache(kb_dir: Path, tmp_path: Path, example_body: Body) -> None:
    """``rediss://:PW@host:port/0?ssl_ca_certs=CA`` through the existing setting: the cache works over TLS."""
    password = f"redis-tls-pw-{uuid.uuid4().hex}"
    server, port, cert = _tls_redis(tmp_path, password)
    url = f"rediss://:{password}@127.0.0.1:{port}/0?ssl_ca_certs={cert}"
    proc = ServiceProcess(tmp_path, {"HIGHWAYLLM_KB_DIR": str(kb_dir), "HIGHWAYLLM_LLM_BACKEND": "none",
                                     "HIGHWAYLLM_REDIS_URL": url, "HIGHWAYLLM_CACHE_PREFIX": "security-tls"},
                          log_level="info")
    try:
        proc.start()
        with httpx.Client(base_url=proc.url, timeout=10.0) as c:
            count("security requests sent", 3)
            assert c.get("/readyz").json()["parts"]["redis"] == "ok"  # a write and a read over TLS
            assert [c.post("/plan", json=example_body).json()["cache"] for _ in range(2)] == ["miss", "hit"]
    finally:
        proc.stop()
        server.terminate()
        server.wait(timeout=10)
    log = proc.log_text()
    assert "rediss://:***@127.0.0.1" in log, log[-2000:]
    assert password not in log, "the Redis password appears in the service log"
