"""API key on and off, body size limit, CORS off by default and on when configured."""

from __future__ import annotations

import json
from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from tests.service.conftest import Body, MakeSettings

KEY = "k3y-with-some-length-0123456789"


@pytest.fixture
def secured(make_settings: MakeSettings) -> Iterator[TestClient]:
    with TestClient(create_app(make_settings(api_key=KEY))) as c:
        yield c


PROTECTED = [("/decide", {}), ("/plan", {"action": "LK"}), ("/safety-check", {"proposed_action": "LK"})]


@pytest.mark.parametrize(("path", "extra"), PROTECTED)
def test_protected_endpoints_need_the_key(secured: TestClient, example_body: Body, path: str, extra: dict) -> None:
    body = {**example_body, **extra}
    missing = secured.post(path, json=body)
    wrong = secured.post(path, json=body, headers={"X-API-Key": KEY[:-1] + "X"})
    empty = secured.post(path, json=body, headers={"X-API-Key": ""})
    for r in (missing, wrong, empty):
        assert r.status_code == 401
        assert r.json() == {"detail": "missing or invalid API key", "code": "unauthorized"}
    # Missing and wrong keys are indistinguishable.
    assert missing.content == wrong.content == empty.content
    assert missing.headers.get("www-authenticate") == wrong.headers.get("www-authenticate")
    ok = secured.post(path, json=body, headers={"X-API-Key": KEY})
    assert ok.status_code == 200, ok.text


def test_auth_comes_before_validation(secured: TestClient) -> None:
    # A bad body without a key learns nothing about the schema.
    assert secured.post("/plan", json={"nonsense": 1}).status_code == 401


@pytest.mark.parametrize("path", ["/healthz", "/readyz", "/metrics", "/docs", "/openapi.json"])
def test_operations_and_docs_stay_open(secured: TestClient, path: str) -> None:
    assert secured.get(path).status_code == 200


def test_openapi_declares_the_key_header(secured: TestClient) -> None:
    spec = secured.get("/openapi.json").json()
    scheme = spec["components"]["securitySchemes"]["APIKey"]
    assert scheme == {**scheme, "type": "apiKey", "in": "header", "name": "X-API-Key"}
    assert spec["paths"]["/plan"]["post"]["security"] == [{"APIKey": []}]


def test_auth_off_by_default(make_settings: MakeSettings, example_body: Body) -> None:
    with TestClient(create_app(make_settings())) as c:
        assert c.post("/decide", json=example_body).status_code == 200
        assert c.post("/decide", json=example_body, headers={"X-API-Key": "anything"}).status_code == 200


def test_body_over_the_limit_is_413(make_settings: MakeSettings, example_body: Body) -> None:
    with TestClient(create_app(make_settings(max_body_bytes=2048))) as c:
        assert c.post("/decide", json=example_body).status_code == 200
        padded = json.dumps(example_body) + " " * 4096  # valid JSON, too long
        r = c.post("/decide", content=padded, headers={"Content-Type": "application/json"})
        assert r.status_code == 413
        assert r.json() == {"detail": "request body larger than 2048 bytes", "code": "payload_too_large"}

        def chunks() -> Iterator[bytes]:  # no Content-Length: streamed with chunked encoding
            yield padded[:1500].encode()
            yield padded[1500:].encode()

        r = c.post("/plan", content=chunks(), headers={"Content-Type": "application/json"})
        assert r.status_code == 413 and r.json()["code"] == "payload_too_large"
        # A streamed body under the limit is replayed intact to the app.
        r = c.post("/decide", content=iter([json.dumps(example_body)[:100].encode(),
                                            json.dumps(example_body)[100:].encode()]),
                   headers={"Content-Type": "application/json"})
        assert r.status_code == 200, r.text


def test_cors_off_by_default(make_settings: MakeSettings) -> None:
    with TestClient(create_app(make_settings())) as c:
        r = c.options("/plan", headers={"Origin": "http://app.example", "Access-Control-Request-Method": "POST"})
        assert "access-control-allow-origin" not in r.headers
        r = c.get("/healthz", headers={"Origin": "http://app.example"})
        assert "access-control-allow-origin" not in r.headers


def test_cors_on_for_configured_origins(make_settings: MakeSettings) -> None:
    with TestClient(create_app(make_settings(cors_origins=["http://app.example"]))) as c:
        r = c.options("/plan", headers={"Origin": "http://app.example", "Access-Control-Request-Method": "POST",
                                        "Access-Control-Request-Headers": "X-API-Key"})
        assert r.status_code == 200
        assert r.headers["access-control-allow-origin"] == "http://app.example"
        r = c.options("/plan", headers={"Origin": "http://evil.example", "Access-Control-Request-Method": "POST"})
        assert r.headers.get("access-control-allow-origin") != "http://evil.example"
