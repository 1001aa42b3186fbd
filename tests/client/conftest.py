"""Fixtures of the client tests: a valid observation and canned service answers."""

from __future__ import annotations

from typing import Any

import pytest

from client.models import Observation


@pytest.fixture
def observation() -> Observation:
    """A three-lane observation with a slower truck ahead of the ego."""
    return Observation.model_validate({
        "ego": {"x_m": 120.0, "y_m": 25.0, "vx_mps": 30.0, "vy_mps": 0.0, "ax_mps2": 0.0, "ay_mps2": 0.0},
        "surrounding": [{"slot": "preceding", "x_m": 160.0, "y_m": 25.1, "vx_mps": 24.0,
                         "length_m": 12.0, "width_m": 2.5}],
        "lanes": {"markings_y_m": [19.2, 23.2, 27.0, 30.9], "ego_lane": 1},
        "time_s": 12.0,
    })


@pytest.fixture
def decide_body() -> dict[str, Any]:
    """A valid ``DecideResponse`` body."""
    return {"action": "LLC", "q_values": {"LLC": 1.5, "RLC": 0.2, "LK": 1.0}, "masked": [],
            "model_version": "dqn-test", "timing": {"total_ms": 1.2, "stages_ms": {"policy": 0.9}}}


@pytest.fixture
def plan_body() -> dict[str, Any]:
    """A valid ``PlanResponse`` body."""
    return {
        "action": "LLC",
        "waypoints": [{"t_s": 1.0, "x_m": 150.0, "y_m": 24.0}, {"t_s": 2.0, "x_m": 180.0, "y_m": 22.5},
                      {"t_s": 3.0, "x_m": 210.0, "y_m": 21.2}],
        "reason": "The truck ahead is slower; the left lane is free.",
        "source": "retrieval", "neighbours": [], "cache": "miss",
        "validation": {"passed": True, "failed_checks": []}, "llm": None,
        "timing": {"total_ms": 3.0},
    }


@pytest.fixture
def safety_body() -> dict[str, Any]:
    """A valid ``SafetyCheckResponse`` body."""
    return {"proposed_action": "LLC", "llm_action": "LLC", "executed_action": "LLC", "agreed": True,
            "gap_acceptance_ok": True, "fast_path": False, "reason": "gap is large", "source": "llm",
            "llm": {"model": "smollm2", "prompt_tokens": 10, "completion_tokens": 5},
            "timing": {"total_ms": 40.0}}
