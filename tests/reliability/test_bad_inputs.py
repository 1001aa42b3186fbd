"""A catalogue of bad inputs sent to a real service over loopback: each gets a clear 4xx.

The service (``highwayllm serve``, one uvicorn worker, backend ``none``, Redis on 6379
with a key prefix of its own, the default 64 KiB body limit) runs in a subprocess.  For
every entry the answer must be the expected 4xx with the stable body
``{"detail", "code"}``; a 422 must name the offending field and say why; no answer may
be a 5xx, carry a traceback or an internal path, or be large (errors are bounded even
for a 10,000-element array).  The service must still answer a valid request afterwards.
"""

from __future__ import annotations

import copy
import gzip
import itertools
import json
import socket
import string
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.reliability.conftest import REDIS_6379_URL, ServiceProcess, assert_no_leak
from tests.reliability.counts import count

pytestmark = pytest.mark.slow

MAX_BODY_BYTES = 64 * 1024  # the service's default limit [bytes]
#: Largest error body accepted [bytes]: errors must not grow with the input.
MAX_ERROR_BYTES = 4096

Body = dict[str, Any]


@dataclass(frozen=True)
class BadInput:
    """One bad request: how to build it and what the answer must say."""

    name: str
    path: str
    make: Callable[[Body], bytes | Iterator[bytes]]  # example body -> request content
    status: tuple[int, ...]  # acceptable statuses (the first is the intended one)
    fields: tuple[str, ...] = ()  # for a 422: a detail item must name one of these fields
    reason_words: tuple[str, ...] = ()  # ... and its reason contain one of these words (lower case)
    content_type: str | None = "application/json"
    extra_headers: dict[str, str] = field(default_factory=dict)


def _set(path: str, value: Any) -> Callable[[Body], bytes]:
    """Set ``observation.ego.vx_mps``-style ``path`` to ``value``; NaN / inf written as Python's json does."""
    def make(body: Body) -> bytes:
        b = copy.deepcopy(body)
        *parents, leaf = path.split(".")
        node: Any = b
        for p in parents:
            node = node[int(p)] if isinstance(node, list) else node[p]
        node[leaf] = value
        return json.dumps(b).encode()
    return make


def _drop(path: str) -> Callable[[Body], bytes]:
    def make(body: Body) -> bytes:
        b = copy.deepcopy(body)
        *parents, leaf = path.split(".")
        node: Any = b
        for p in parents:
            node = node[p]
        del node[leaf]
        return json.dumps(b).encode()
    return make


def _raw(content: bytes) -> Callable[[Body], bytes]:
    return lambda _body: content


def _with(key: str, value: Any) -> Callable[[Body], bytes]:
    return lambda body: json.dumps({**body, key: value}).encode()


def _short_names(n: int) -> list[str]:
    """``n`` distinct keys of 1 to 3 letters (7,700 of them fit a body under the limit)."""
    names = (map("".join, itertools.product(string.ascii_letters, repeat=r)) for r in (1, 2, 3))
    return list(itertools.islice(itertools.chain.from_iterable(names), n))


def _huge_surrounding(body: Body) -> bytes:
    b = copy.deepcopy(body)
    b["observation"]["surrounding"] = [{"slot": "preceding", "x_m": 1.0, "y_m": 1.0, "vx_mps": 1.0}] * 10_000
    return json.dumps(b).encode()


def _many_small_surrounding(body: Body) -> bytes:
    # 10,000 entries small enough to pass the body limit: the length check must answer, not
    # one error per element.
    b = copy.deepcopy(body)
    b["observation"]["surrounding"] = [{}] * 10_000
    return json.dumps(b).encode()


def _oversized(body: Body) -> bytes:
    return json.dumps({**body, "padding": "x" * (MAX_BODY_BYTES + 1)}).encode()


def _chunked_oversized(body: Body) -> Iterator[bytes]:
    # A streamed body (no Content-Length): the limit must hold while reading.
    data = _oversized(body)
    for i in range(0, len(data), 8192):
        yield data[i:i + 8192]


VX = "observation.ego.vx_mps"
EGO = "observation.ego"
CATALOGUE: tuple[BadInput, ...] = (
    # --- non-finite numbers (JSON has none; Python's json and many clients send them) ----------
    BadInput("NaN speed", "/decide", _set(VX, float("nan")), (422,), (VX,), ("finite",)),
    BadInput("+Infinity speed", "/decide", _set(VX, float("inf")), (422,), (VX,), ("finite",)),
    BadInput("-Infinity position", "/plan", _set("observation.ego.x_m", float("-inf")), (422,),
             ("observation.ego.x_m",), ("finite",)),
    BadInput("NaN lane marking", "/decide", _set("observation.lanes.markings_y_m", [19.2, float("nan"), 27.0]),
             (422,), ("observation.lanes.markings_y_m.1",), ("finite",)),
    BadInput("NaN neighbour speed", "/safety-check",
             _set("observation.surrounding.0.vx_mps", float("nan")), (422,),
             ("observation.surrounding.0.vx_mps",), ("finite",)),
    BadInput("1e400 overflows to inf", "/decide", lambda b: json.dumps(b).replace('"vx_mps": 30.0',
                                                                                   '"vx_mps": 1e400', 1).encode(),
             (422,), (VX,), ("finite",)),
    BadInput("NaN time", "/decide", _set("observation.time_s", float("nan")), (422,), ("observation.time_s",),
             ("finite",)),
    # --- negative or absurd physical values --------------------------------------------------------
    BadInput("negative speed", "/decide", _set(VX, -5.0), (422,), (VX,), ("greater than or equal",)),
    BadInput("absurd speed 1e9 m/s", "/plan", _set(VX, 1e9), (422,), (VX,), ("less than or equal",)),
    BadInput("absurd acceleration", "/decide", _set("observation.ego.ax_mps2", 500.0), (422,),
             ("observation.ego.ax_mps2",), ("less than",)),
    BadInput("zero vehicle length", "/decide", _set("observation.ego.length_m", 0.0), (422,),
             ("observation.ego.length_m",), ("greater than",)),
    BadInput("negative time", "/decide", _set("observation.time_s", -1.0), (422,), ("observation.time_s",),
             ("greater than",)),
    BadInput("lane markings not ascending", "/decide",
             _set("observation.lanes.markings_y_m", [27.0, 23.2, 19.2]), (422,), ("observation.lanes",),
             ("ascend",)),
    BadInput("ego lane does not exist", "/decide", _set("observation.lanes.ego_lane", 5), (422,),
             ("observation.lanes",), ("does not exist",)),
    # --- incoherent observations (before: planned around, LLC executed) --------------------------------
    BadInput("ego y outside its ego_lane", "/safety-check",
             lambda b: _set("observation.lanes.markings_y_m", [0.0, 4.0, 8.0, 12.0])(json.loads(_set(
                 "observation.lanes.ego_lane", 1)(b))), (422,), ("observation",), ("outside lane 1",)),
    BadInput("ego y one lane off", "/plan", _set("observation.ego.y_m", 21.0), (422,), ("observation",),
             ("ego_lane must be the lane",)),
    BadInput("lane markings at 1e16 m", "/decide",
             _set("observation.lanes.markings_y_m", [1e16, 1e16 + 4.0, 1e16 + 8.0]), (422,),
             ("observation.lanes.markings_y_m.0",), ("less than or equal",)),
    BadInput("RLC from the rightmost lane", "/plan",
             lambda b: json.dumps({**b, "action": "RLC", "observation": {
                 **b["observation"], "lanes": {**b["observation"]["lanes"], "ego_lane": 2},
                 "ego": {**b["observation"]["ego"], "y_m": 29.0}, "surrounding": []}}).encode(), (422,), ("action",),
             ("impossible",)),
    BadInput("two vehicles in one slot", "/decide",
             _set("observation.surrounding.1.slot", "preceding"), (422,), ("observation",), ("slot",)),
    # the example: ego at x 120 m in lane 1 (23.2..27.0 m), a truck preceding at x 160 m, a car
    # left_following at x 70 m in lane 0
    BadInput("preceding vehicle 50 m behind the ego", "/plan", _set("observation.surrounding.0.x_m", 70.0),
             (422,), ("observation.surrounding.0.x_m",), ("ahead of the ego",)),
    BadInput("following vehicle 40 m ahead of the ego", "/decide", _set("observation.surrounding.0.slot", "following"),
             (422,), ("observation.surrounding.0.x_m",), ("behind the ego",)),
    BadInput("left_preceding vehicle in the right lane", "/safety-check", lambda b: _set("observation.surrounding", [
        b["observation"]["surrounding"][0], {"slot": "left_preceding", "x_m": 170.0, "y_m": 29.0, "vx_mps": 30.0}])(b),
             (422,), ("observation.surrounding.1.y_m",), ("lane 0",)),
    BadInput("left_alongside vehicle 50 m behind the ego", "/decide",
             _set("observation.surrounding.1.slot", "left_alongside"), (422,), ("observation.surrounding.1.x_m",),
             ("beside the ego",)),
    BadInput("right slot from the rightmost lane", "/plan",
             lambda b: json.dumps({**b, "observation": {
                 **b["observation"], "lanes": {**b["observation"]["lanes"], "ego_lane": 2},
                 "ego": {**b["observation"]["ego"], "y_m": 29.0},
                 "surrounding": [{"slot": "right_following", "x_m": 90.0, "y_m": 32.0, "vx_mps": 30.0}]}}).encode(),
             (422,), ("observation.surrounding.0.slot",), ("rightmost",)),
    # --- wrong types -------------------------------------------------------------------------------
    BadInput("bool for a float", "/decide", _set(VX, True), (422,), (VX,), ("number",)),
    BadInput("string for a number", "/decide", _set(VX, "30"), (422,), (VX,), ("number",)),
    BadInput("float for the lane index", "/decide", _set("observation.lanes.ego_lane", 1.5), (422,),
             ("observation.lanes.ego_lane",), ("integer",)),
    BadInput("string for the lane index", "/plan", _set("observation.lanes.ego_lane", "1"), (422,),
             ("observation.lanes.ego_lane",), ("integer",)),
    BadInput("object for a number", "/decide", _set(VX, {"value": 30}), (422,), (VX,), ("number",)),
    BadInput("null for a number", "/decide", _set(VX, None), (422,), (VX,), ("number",)),
    BadInput("unknown action", "/plan", _with("action", "JUMP"), (422,), ("action",), ("llc",)),
    BadInput("lower-case action", "/safety-check", _with("proposed_action", "llc"), (422,), ("proposed_action",),
             ("llc",)),
    BadInput("unknown slot", "/decide", _set("observation.surrounding.0.slot", "behind"), (422,),
             ("observation.surrounding.0.slot",), ("preceding",)),
    BadInput("observation is a list", "/decide", _raw(b'{"observation": [1, 2, 3]}'), (422,), ("observation",),
             ("dictionary", "object")),
    # --- missing and extra fields --------------------------------------------------------------------
    BadInput("missing ego speed", "/decide", _drop(VX), (422,), (VX,), ("required",)),
    BadInput("missing ego", "/plan", _drop(EGO), (422,), (EGO,), ("required",)),
    BadInput("missing observation", "/decide", _raw(b"{}"), (422,), ("observation",), ("required",)),
    BadInput("missing proposed_action", "/safety-check", _drop("proposed_action"), (422,),
             ("proposed_action",), ("required",)),
    BadInput("extra top-level field", "/decide", _with("debug", True), (422,), ("debug",), ("extra",)),
    BadInput("extra field in ego", "/plan", _set("observation.ego.z_m", 1.0), (422,), ("observation.ego.z_m",),
             ("extra",)),
    # --- duplicate keys (json.loads keeps the last one silently) ---------------------------------------
    BadInput("duplicate key hides a NaN", "/decide", lambda b: json.dumps(b).replace(
        '"vx_mps": 30.0', '"vx_mps": NaN, "vx_mps": 30.0', 1).encode(), (422,), (VX,), ("duplicate",)),
    BadInput("duplicate top-level key", "/plan", lambda b: json.dumps(b)[:-1].encode() + b', "action": "LK"}',
             (422,), ("action",), ("duplicate",)),
    BadInput("duplicate key in a list element", "/safety-check", lambda b: json.dumps(b).replace(
        '"slot": "preceding"', '"slot": "preceding", "slot": "following"', 1).encode(), (422,),
             ("observation.surrounding.0.slot",), ("duplicate",)),
    # --- huge arrays ---------------------------------------------------------------------------------
    BadInput("10,000 surrounding vehicles (over the body limit)", "/decide", _huge_surrounding, (413,)),
    BadInput("10,000 empty surrounding entries (under the limit)", "/decide", _many_small_surrounding, (422,),
             ("observation.surrounding",), ("at most 8",)),
    BadInput("10,000 lane markings", "/plan", _set("observation.lanes.markings_y_m", [1.0] * 10_000), (422,),
             ("observation.lanes.markings_y_m",), ("at most 9",)),
    BadInput("7,700 extra keys (under the body limit)", "/decide",
             lambda b: json.dumps({**b, **dict.fromkeys(_short_names(7_700), 0)}, separators=(",", ":")).encode(),
             (422,), ("body",), ("object keys",)),
    BadInput("9 surrounding vehicles", "/decide",
             lambda b: _set("observation.surrounding", [b["observation"]["surrounding"][0]] * 9)(b), (422,),
             ("observation.surrounding",), ("at most 8",)),
    # --- oversized and non-JSON bodies ------------------------------------------------------------------
    BadInput("body over max_body_bytes", "/plan", _oversized, (413,)),
    BadInput("chunked body over max_body_bytes", "/decide", _chunked_oversized, (413,)),
    BadInput("declared Content-Length over the limit", "/safety-check", _raw(b"{}"), (413,),
             extra_headers={"Content-Length": str(10 * MAX_BODY_BYTES)}),
    BadInput("truncated JSON", "/decide", _raw(b'{"observation": {"ego": '), (422,), ("body",), ("json",)),
    BadInput("plain text", "/decide", _raw(b"hello, planner"), (422,), ("body",), ("json",)),
    BadInput("not UTF-8", "/plan", _raw(b"\xff\xfe{\x00"), (400, 422), ("body",), ("json",)),
    BadInput("nesting 20,000 deep", "/decide", _raw(b"[" * 20_000 + b"]" * 20_000), (400,)),
    BadInput("integer of 5,000 digits", "/decide",
             lambda b: json.dumps(b).replace('"vx_mps": 30.0', '"vx_mps": ' + "9" * 5000, 1).encode(), (400, 422)),
    BadInput("JSON null", "/decide", _raw(b"null"), (422,), ("body",), ("dictionary", "object")),
    BadInput("JSON array", "/safety-check", _raw(b"[]"), (422,), ("body",), ("dictionary", "object")),
    BadInput("empty body", "/decide", _raw(b""), (422,), ("body",), ("required",)),
    # --- wrong content type or encoding: 415 (before: 422 "valid dictionary", 400 "error parsing") ----------
    BadInput("valid JSON sent as text/plain", "/decide", lambda b: json.dumps(b).encode(), (415,),
             content_type="text/plain"),
    BadInput("form-encoded body", "/plan", _raw(b"observation=1"), (415,),
             content_type="application/x-www-form-urlencoded"),
    BadInput("no Content-Type", "/decide", lambda b: json.dumps(b).encode(), (415,), content_type=None),
    BadInput("gzip-compressed body", "/decide", lambda b: gzip.compress(json.dumps(b).encode()), (415,),
             extra_headers={"Content-Encoding": "gzip"}),
    BadInput("Content-Encoding br", "/safety-check", lambda b: json.dumps(b).encode(), (415,),
             extra_headers={"Content-Encoding": "br"}),
    # --- routing ---------------------------------------------------------------------------------------------
    BadInput("unknown path", "/nowhere", _raw(b"{}"), (404,)),
    BadInput("GET on a POST endpoint", "GET /plan", _raw(b""), (405,)),
)


@pytest.fixture(scope="module")
def service(kb_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServiceProcess]:
    proc = ServiceProcess(tmp_path_factory.mktemp("bad-inputs"), {
        "HIGHWAYLLM_KB_DIR": str(kb_dir), "HIGHWAYLLM_LLM_BACKEND": "none", "HIGHWAYLLM_REDIS_URL": REDIS_6379_URL,
        "HIGHWAYLLM_CACHE_PREFIX": f"bad-inputs-{uuid.uuid4().hex[:8]}"}, access_log=False)
    proc.start()
    try:
        yield proc
    finally:
        proc.stop()


@pytest.fixture(scope="module")
def http(service: ServiceProcess) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=service.url, timeout=10.0) as client:
        yield client


def raw_request(http: httpx.Client, method: str, path: str, content: bytes | Iterator[bytes],
                headers: dict[str, str]) -> httpx.Response:
    """Send the request bytes as given over a plain socket and parse the answer."""
    url = http.base_url
    data = content if isinstance(content, bytes) else b"".join(content)
    head = f"{method} {path} HTTP/1.1\r\nHost: {url.host}:{url.port}\r\nConnection: close\r\n"
    head += "".join(f"{k}: {v}\r\n" for k, v in headers.items())
    with socket.create_connection((url.host, url.port), timeout=10.0) as sock:
        sock.sendall(head.encode() + b"\r\n" + data)
        chunks = []
        while chunk := sock.recv(65536):
            chunks.append(chunk)
    raw = b"".join(chunks)
    status_line, _, rest = raw.partition(b"\r\n")
    header_block, _, body = rest.partition(b"\r\n\r\n")
    response_headers = [tuple(h.decode().split(": ", 1)) for h in header_block.split(b"\r\n") if h]
    return httpx.Response(int(status_line.split()[1]), headers=response_headers, content=body)


def _base_body(example_body: Body, path: str) -> Body:
    if path == "/plan":
        return {**example_body, "action": "LLC"}
    if path == "/safety-check":
        return {**example_body, "proposed_action": "LLC"}
    return example_body


def send(http: httpx.Client, item: BadInput, example_body: Body) -> httpx.Response:
    """Send ``item`` (its own connection when the server may close it after a 413)."""
    method, path = item.path.split() if " " in item.path else ("POST", item.path)
    content = item.make(_base_body(example_body, path))
    headers = dict(item.extra_headers)
    if item.content_type is not None:
        headers["Content-Type"] = item.content_type
    count("bad inputs sent")
    if "Content-Length" in headers:  # a lying Content-Length: httpx refuses to send one, a socket does not
        key = {"X-API-Key": http.headers["X-API-Key"]} if "X-API-Key" in http.headers else {}
        return raw_request(http, method, path, content, {**key, **headers})
    if 413 in item.status:  # the server answers before reading everything and closes the connection
        with httpx.Client(base_url=str(http.base_url), timeout=10.0, headers=http.headers) as one_off:
            return one_off.request(method, path, content=content, headers=headers)
    return http.request(method, path, content=content, headers=headers)


@pytest.mark.parametrize("item", CATALOGUE, ids=[c.name for c in CATALOGUE])
def test_bad_input_gets_a_clear_4xx(http: httpx.Client, example_body: Body, item: BadInput) -> None:
    r = send(http, item, example_body)
    assert r.status_code in item.status, (item.name, r.status_code, r.text[:500])
    assert len(r.content) <= MAX_ERROR_BYTES, (item.name, len(r.content))
    assert_no_leak(r.text)
    body = r.json()
    assert set(body) == {"detail", "code"}, body
    assert isinstance(body["code"], str) and body["code"]
    if r.status_code == 422:
        assert body["code"] == "validation_error"
        items = body["detail"]
        assert isinstance(items, list) and items, body
        assert all({"field", "reason", "type"} <= set(i) and i["reason"] for i in items), items
        named = [i for i in items if any(i["field"] == f or i["field"].startswith(f + ".") for f in item.fields)]
        assert named, f"{item.name}: no detail names {item.fields}: {items}"
        if item.reason_words:
            reasons = " ".join(i["reason"].lower() for i in named)
            assert any(w in reasons for w in item.reason_words), f"{item.name}: reason {reasons!r}"
    else:
        assert isinstance(body["detail"], str) and body["detail"], body
    if r.status_code == 413:
        assert body["code"] == "payload_too_large" and str(MAX_BODY_BYTES) in body["detail"]
    if r.status_code == 415:
        assert body["code"] == "unsupported_media_type", body


def test_the_service_still_answers_after_the_catalogue(http: httpx.Client, example_body: Body,
                                                        service: ServiceProcess) -> None:
    for item in CATALOGUE:  # the whole catalogue again, then valid requests must still work
        assert send(http, item, example_body).status_code < 500, item.name
    for path in ("/decide", "/plan", "/safety-check"):
        r = http.post(path, json=_base_body(example_body, path))
        assert r.status_code == 200, (path, r.text)
    assert service.proc is not None and service.proc.poll() is None
    assert "Traceback" not in service.log_text(), service.log_text()[-3000:]


def test_the_key_bound_is_far_above_the_largest_valid_body(http: httpx.Client, example_body: Body) -> None:
    from service.routes.body import MAX_BODY_KEYS

    obs = copy.deepcopy(example_body["observation"])  # ego at x 120 m in lane 1 of 3, lanes 19.2..30.9 m
    place = {"preceding": (160.0, 25.1), "following": (80.0, 25.1), "left_preceding": (150.0, 21.2),
             "left_alongside": (122.0, 21.2), "left_following": (90.0, 21.2), "right_preceding": (150.0, 29.0),
             "right_alongside": (118.0, 29.0), "right_following": (90.0, 29.0)}
    obs["surrounding"] = [{"slot": s, "x_m": x, "y_m": y, "vx_mps": 28.0, "vy_mps": 0.0, "length_m": 4.5,
                           "width_m": 1.9} for s, (x, y) in place.items()]
    body = {"observation": obs, "action": "LK"}  # every field of the contract set
    keys = 2 + len(obs) + len(obs["ego"]) + sum(len(v) for v in obs["surrounding"]) + len(obs["lanes"])
    assert keys == 72 and MAX_BODY_KEYS >= 3 * keys
    assert http.post("/plan", json=body).status_code == 200


def test_catalogue_covers_every_kind_the_issue_names() -> None:
    names = " ".join(c.name.lower() for c in CATALOGUE)
    for kind in ("nan", "infinity", "negative", "absurd", "bool", "string", "missing", "extra", "10,000",
                 "max_body_bytes", "plain text", "content-type", "empty body"):
        assert kind in names, kind
