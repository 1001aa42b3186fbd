"""The real app (real policy checkpoint, real FAISS knowledge base, Redis, backend none): every endpoint.

Happy paths check the answers' content against the parts the app loaded; error paths
check the stable body ``{detail, code}`` and that 422s name the field and the reason.
TestClient re-raises any server exception, so a 500 anywhere fails the test.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from client.models import ACTION_ORDER, Action, CacheStatus, Observation, PlanSource
from service.app import create_app
from service.policy import DEFAULT_CHECKPOINT, load_policy
from service.retrieval.kb import KnowledgeBase
from tests.service.conftest import Body, MakeSettings


@pytest.fixture
def client(make_settings: MakeSettings) -> Iterator[TestClient]:
    with TestClient(create_app(make_settings())) as c:
        yield c


def with_lane(body: dict[str, Any], lane: int) -> dict[str, Any]:
    """The example body moved to another lane of its three (y at that lane's centre, no neighbours)."""
    b = copy.deepcopy(body)
    obs = b["observation"]
    m = obs["lanes"]["markings_y_m"]
    obs["lanes"]["ego_lane"] = lane
    obs["ego"]["y_m"] = (m[lane] + m[lane + 1]) / 2.0
    obs["surrounding"] = []
    return b


# --- happy paths -------------------------------------------------------------------------------


def test_decide_matches_the_loaded_policy(client: TestClient, example_body: Body) -> None:
    r = client.post("/decide", json=example_body)
    assert r.status_code == 200, r.text
    body = r.json()
    expected = load_policy(DEFAULT_CHECKPOINT).decide(Observation.model_validate(example_body["observation"]))
    assert body["action"] == expected.action.value
    assert set(body["q_values"]) == {a.value for a in ACTION_ORDER}
    assert body["q_values"] == pytest.approx({a.value: q for a, q in expected.q_values.items()})
    assert body["model_version"] == load_policy(DEFAULT_CHECKPOINT).version
    assert body["timing"]["total_ms"] >= body["timing"]["stages_ms"]["policy"] > 0


def test_decide_masks_lanes_that_do_not_exist(client: TestClient, example_body: Body) -> None:
    left = client.post("/decide", json=with_lane(example_body, 0)).json()
    right = client.post("/decide", json=with_lane(example_body, 2)).json()
    assert "LLC" in left["masked"] and left["action"] != "LLC"
    assert "RLC" in right["masked"] and right["action"] != "RLC"


def test_decide_with_the_shielded_checkpoint_lists_the_lane_change_the_gap_rule_rejects(
        make_settings: MakeSettings, example_body: Body) -> None:
    # The example's left follower closes in 50 m behind: the gap rule rejects LLC (the right lane is empty).
    path = DEFAULT_CHECKPOINT.parent / "dqn_shield_reactive.pt"
    with TestClient(create_app(make_settings(policy_checkpoint=path))) as c:
        body = c.post("/decide", json=example_body).json()
    assert body["masked"] == ["LLC"] and body["action"] != "LLC"
    assert body["model_version"] == load_policy(path).version


@pytest.mark.parametrize("action", [Action.LLC, Action.RLC, Action.LK])
def test_plan_returns_three_timed_waypoints_from_neighbours_of_that_maneuver(client: TestClient,
                                                                             example_body: Body, kb_dir: Path,
                                                                             action: Action) -> None:
    kb = KnowledgeBase.load(kb_dir)
    r = client.post("/plan", json={**example_body, "action": action.value})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["action"] == action.value
    assert [w["t_s"] for w in body["waypoints"]] == pytest.approx([kb.plan_step_s * k for k in (1, 2, 3)])
    xs = [w["x_m"] for w in body["waypoints"]]
    assert xs == sorted(xs) and xs[0] > example_body["observation"]["ego"]["x_m"]
    ys = [w["y_m"] for w in body["waypoints"]]
    y0 = example_body["observation"]["ego"]["y_m"]
    if action is Action.LLC:
        assert ys[-1] < y0  # left = smaller y
    elif action is Action.RLC:
        assert ys[-1] > y0
    assert body["source"] == PlanSource.RETRIEVAL.value and body["llm"] is None
    assert body["validation"] == {"passed": True, "failed_checks": []}
    assert body["reason"]
    # The neighbours are exactly FAISS's answer for this state, restricted to the maneuver.
    obs = Observation.model_validate(example_body["observation"])
    expected = kb.search(kb.features(obs), k=3, maneuver=action)
    assert [n["source"] for n in body["neighbours"]] == [n.source for n in expected]
    assert [n["distance"] for n in body["neighbours"]] == pytest.approx([n.distance for n in expected])
    assert all(n["maneuver"] == action.value for n in body["neighbours"])
    assert body["cache"] in (CacheStatus.MISS.value, CacheStatus.HIT.value)
    stages = body["timing"]["stages_ms"]
    assert {"features", "cache", "planner"} <= set(stages)


def test_plan_without_action_uses_the_policy(client: TestClient, example_body: Body) -> None:
    decided = client.post("/decide", json=example_body).json()["action"]
    body = client.post("/plan", json=example_body).json()
    assert body["action"] == decided
    assert "policy" in body["timing"]["stages_ms"]


def test_safety_check_fast_path_and_gap_acceptance(client: TestClient, example_body: Body) -> None:
    lk = client.post("/safety-check", json={**example_body, "proposed_action": "LK"}).json()
    assert lk["fast_path"] is True and lk["executed_action"] == "LK" and lk["llm_action"] is None
    # Free right lane: gap acceptance passes and, with no LLM, the proposal runs.
    free = client.post("/safety-check", json={**with_lane(example_body, 1), "proposed_action": "RLC"}).json()
    assert free["fast_path"] is False and free["gap_acceptance_ok"] is True and free["executed_action"] == "RLC"
    assert free["source"] == "retrieval" and free["reason"]
    # A vehicle alongside on the left: LLC is refused and the ego keeps its lane.
    blocked = with_lane(example_body, 1)
    obs = blocked["observation"]
    obs["surrounding"] = [{"slot": "left_alongside", "x_m": obs["ego"]["x_m"] + 1.0, "y_m": 21.2, "vx_mps": 30.0}]
    refused = client.post("/safety-check", json={**blocked, "proposed_action": "LLC"}).json()
    assert refused["gap_acceptance_ok"] is False and refused["executed_action"] == "LK"
    assert refused["proposed_action"] == "LLC"


@pytest.mark.parametrize("phantom", [True, False])
def test_a_short_view_behind_vetoes_a_lane_change_unless_the_phantom_is_off(make_settings: MakeSettings,
                                                                            example_body: Body, phantom: bool) -> None:
    # The free right lane of the test above, but the client sees only 5 m back (the start of a recorded section).
    body = with_lane(example_body, 1)
    body["observation"]["visible_behind_m"] = 5.0
    with TestClient(create_app(make_settings(safety_phantom=phantom))) as c:
        r = c.post("/safety-check", json={**body, "proposed_action": "RLC"})
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["gap_acceptance_ok"] is not phantom and out["executed_action"] == ("LK" if phantom else "RLC")
    if phantom:
        assert "assumed just out of view behind" in out["reason"]


def test_health_and_readiness(client: TestClient) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
    r = client.get("/readyz")
    assert r.status_code == 200
    body = r.json()
    assert body["status"] == "ready" and body["down"] == []
    assert body["parts"] == {"redis": "ok", "llm": "disabled", "kb": "ok", "policy": "ok"}
    assert body["versions"]["llm_backend"] == "none" and body["versions"]["llm_prompt_style"] == "none"


def test_openapi_examples_work_when_sent(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    sent = 0
    for path in ("/decide", "/plan", "/safety-check"):
        op = spec["paths"][path]["post"]
        assert op["summary"] and op["description"]
        examples = op["requestBody"]["content"]["application/json"]["examples"]
        assert examples
        for example in examples.values():
            r = client.post(path, json=example["value"])
            assert r.status_code == 200, (path, r.text)
            sent += 1
    assert sent >= 4
    assert client.get("/docs").status_code == 200
    root = client.get("/", follow_redirects=False)
    assert root.status_code == 307 and root.headers["location"] == "/docs"


# --- error paths -----------------------------------------------------------------------------


def _set(body: dict[str, Any], path: str, value: Any) -> dict[str, Any]:
    b = copy.deepcopy(body)
    node: Any = b
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[int(k)] if isinstance(node, list) else node[k]
    last = keys[-1]
    if value is _DELETE:
        del node[last]
    elif isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return b


_DELETE = object()

BAD_FIELDS = [
    ("observation.ego.vx_mps", True, "observation.ego.vx_mps"),  # a bool is not a float
    ("observation.ego.vx_mps", "30", "observation.ego.vx_mps"),  # nor a numeric string
    ("observation.ego.vx_mps", -1.0, "observation.ego.vx_mps"),  # physical range
    ("observation.ego.ax_mps2", 1e300, "observation.ego.ax_mps2"),
    ("observation.surrounding.0.ax_mps2", -20.0, "observation.surrounding.0.ax_mps2"),  # physical range
    ("observation.ego.x_m", None, "observation.ego.x_m"),
    ("observation.ego.y_m", _DELETE, "observation.ego.y_m"),
    ("observation.ego.wings", 2, "observation.ego.wings"),  # unknown field
    ("observation.surrounding.0.slot", "above", "observation.surrounding.0.slot"),
    ("observation.lanes.ego_lane", 3, "observation.lanes"),  # lane that does not exist
    ("observation.lanes.ego_lane", 1.0, "observation.lanes.ego_lane"),  # an int, strictly
    ("observation.lanes.markings_y_m", [19.2, 18.0], "observation.lanes"),  # not ascending
    ("observation.lanes.markings_y_m", [], "observation.lanes.markings_y_m"),
    ("observation.surrounding", [{"slot": "preceding", "x_m": 1.0, "y_m": 1.0, "vx_mps": 1.0}] * 2,
     "observation"),  # one vehicle per slot (a model-level check: the reason names "surrounding")
    ("observation", [], "observation"),
    ("observation", _DELETE, "observation"),
    ("extra", 1, "extra"),
]


@pytest.mark.parametrize("path", ["/decide", "/plan", "/safety-check"])
@pytest.mark.parametrize(("field", "value", "reported"), BAD_FIELDS,
                         ids=[f"{f}={v!r}"[:60] for f, v, _ in BAD_FIELDS])
def test_bad_fields_are_422_naming_field_and_reason(client: TestClient, example_body: Body, path: str,
                                                    field: str, value: Any, reported: str) -> None:
    body = {**example_body, "proposed_action": "LLC"} if path == "/safety-check" else example_body
    r = client.post(path, json=_set(body, field, value))
    assert r.status_code == 422, r.text
    err = r.json()
    assert err["code"] == "validation_error" and set(err) == {"detail", "code"}
    fields = [item["field"] for item in err["detail"]]
    assert reported in fields, fields
    assert all(item["reason"] for item in err["detail"])


@pytest.mark.parametrize(("path", "field", "value"), [
    ("/plan", "action", "JUMP"), ("/plan", "action", 1), ("/safety-check", "proposed_action", "lk"),
    ("/safety-check", "proposed_action", None)])
def test_bad_actions_are_422(client: TestClient, example_body: Body, path: str, field: str, value: Any) -> None:
    r = client.post(path, json={**example_body, field: value})
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == field


def test_impossible_lane_change_is_422_on_action(client: TestClient, example_body: Body) -> None:
    r = client.post("/plan", json={**with_lane(example_body, 0), "action": "LLC"})
    assert r.status_code == 422
    assert r.json() == {"code": "validation_error", "detail": [
        {"field": "action", "type": "value_error",
         "reason": "LLC is impossible from lane 0 (the leftmost lane): there is no lane to the left"}]}
    r = client.post("/plan", json={**with_lane(example_body, 2), "action": "RLC"})
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "action"


@pytest.mark.parametrize(("content", "content_type"), [
    (b'{"observation": ', "application/json"),  # truncated JSON
    (b"", "application/json"),  # empty body
    (b"[1, 2]", "application/json"),  # not an object
    (b'"hello"', "application/json"),
])
def test_malformed_bodies_are_422(client: TestClient, content: bytes, content_type: str) -> None:
    for path in ("/decide", "/plan", "/safety-check"):
        r = client.post(path, content=content, headers={"Content-Type": content_type})
        assert r.status_code == 422, (path, r.text)
        assert r.json()["code"] == "validation_error"
        assert all({"field", "reason"} <= set(item) for item in r.json()["detail"])


@pytest.mark.parametrize("headers", [{"Content-Type": "text/plain"}, {},
                                     {"Content-Type": "application/json", "Content-Encoding": "gzip"}])
def test_bodies_that_are_not_plain_json_are_415(client: TestClient, headers: dict[str, str]) -> None:
    for path in ("/decide", "/plan", "/safety-check"):
        r = client.post(path, content=b'{"observation": 1}', headers=headers)
        assert r.status_code == 415, (path, r.text)
        assert r.json()["code"] == "unsupported_media_type"


def test_undecodable_body_is_a_400_with_the_stable_body(client: TestClient) -> None:
    r = client.post("/plan", content=b"\xff\xfe\x00", headers={"Content-Type": "application/json"})
    assert r.status_code == 400
    assert r.json() == {"detail": "There was an error parsing the body", "code": "bad_request"}


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_numbers_are_rejected(client: TestClient, example_body: Body, token: str) -> None:
    # Python's json module reads these tokens, so they reach validation, which must refuse them.
    text = json.dumps(example_body).replace('"vx_mps": 30.0', f'"vx_mps": {token}', 1)
    assert token in text
    r = client.post("/decide", content=text, headers={"Content-Type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"][0]["field"] == "observation.ego.vx_mps"


def test_a_422_stays_small_however_many_errors_the_body_has(client: TestClient, example_body: Body) -> None:
    from service.errors import MAX_FIELD_CHARS, MAX_VALIDATION_ITEMS

    # 150 unknown keys: under the body's key bound (service.routes.body), so pydantic reports each.
    many = {**example_body, "observation": {**example_body["observation"],
                                            **{f"k{i}": 0 for i in range(150)}}}
    r = client.post("/decide", json=many)
    assert r.status_code == 422 and len(r.content) < 8_000, len(r.content)
    detail = r.json()["detail"]
    assert len(detail) == MAX_VALIDATION_ITEMS + 1
    assert detail[0]["field"] == "observation.k0" and detail[-1] == {
        "field": "body", "reason": f"and {150 - MAX_VALIDATION_ITEMS} more errors", "type": "too_many_errors"}
    # 3,000: refused before pydantic runs, in one small error.
    r = client.post("/decide", json={**example_body, **{f"k{i}": 0 for i in range(3000)}})
    assert r.status_code == 422 and len(r.content) < 1_000 and r.json()["detail"][0]["type"] == "too_many_keys"
    long_key = {**example_body, "x" * 40_000: 1}
    r = client.post("/decide", json=long_key)
    assert r.status_code == 422 and len(r.content) < 2_000
    field = r.json()["detail"][0]["field"]
    assert len(field) == MAX_FIELD_CHARS and field.startswith("xxx") and field.endswith("…")


def test_unknown_paths_and_methods_have_the_stable_body(client: TestClient) -> None:
    r = client.get("/nowhere")
    assert r.status_code == 404 and r.json() == {"detail": "Not Found", "code": "not_found"}
    r = client.get("/plan")
    assert r.status_code == 405 and r.json()["code"] == "method_not_allowed"
    assert "POST" in r.headers["allow"]


def test_unexpected_errors_are_a_generic_500_without_traceback(make_settings: MakeSettings, example_body: Body) -> None:
    import dataclasses

    from service.deps import get_services

    class Broken:
        version = "broken"

        def decide(self, obs: Observation) -> None:
            raise RuntimeError("secret internal detail")

    app = create_app(make_settings())
    with TestClient(app, raise_server_exceptions=False) as c:
        real = app.state.services
        app.dependency_overrides[get_services] = lambda: dataclasses.replace(real, policy=Broken())
        r = c.post("/decide", json=example_body)
    assert r.status_code == 500
    assert r.json() == {"detail": "internal error", "code": "internal_error"}
    assert "secret" not in r.text and "Traceback" not in r.text


def test_plan_without_any_neighbour_still_answers(make_settings: MakeSettings, example_body: Body) -> None:
    """A knowledge base with no window of the maneuver (a small KB may have no RLC): the planner copes."""
    import dataclasses

    from service.deps import get_services

    class EmptyKB:
        def __init__(self, kb: KnowledgeBase) -> None:
            self.version, self.plan_step_s, self.features = kb.version + "-empty", kb.plan_step_s, kb.features
            self.horizon_steps = kb.horizon_steps

        def search(self, features: Any, k: int = 3, maneuver: Action | None = None) -> list[Any]:
            return []

    app = create_app(make_settings())
    with TestClient(app) as c:
        real = app.state.services
        app.dependency_overrides[get_services] = lambda: dataclasses.replace(real, retriever=EmptyKB(real.retriever))
        r = c.post("/plan", json={**example_body, "action": "RLC"})
    assert r.status_code == 200, r.text
    assert r.json()["neighbours"] == [] and len(r.json()["waypoints"]) == 3


def test_prebuilt_services_are_used_once_and_must_match_the_settings(make_settings: MakeSettings,
                                                                     example_body: Body) -> None:
    from service.app import build_services
    from service.metrics import Metrics

    settings = make_settings()
    services = build_services(settings, Metrics())
    with pytest.raises(ValueError, match="other settings"):
        create_app(make_settings(), services=services)
    app = create_app(settings, services=services)
    with TestClient(app) as c:
        assert app.state.services is services
        assert c.post("/decide", json=example_body).status_code == 200
        assert "highwayllm_http_requests_total" in services.metrics.render()[0].decode()
