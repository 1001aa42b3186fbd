"""Observations, neighbours and a scripted backend for the LLM-layer tests."""

from __future__ import annotations

import json
from collections.abc import Callable

from client.models import Action, EgoState, LaneGeometry, Observation, Slot, SurroundingVehicle
from service.llm.base import ChatMessage, LLMError, LLMReply, LLMTask
from service.ports import Neighbour

MARKINGS = [19.2, 23.2, 27.0, 30.9]  # three lanes; centres 21.2, 25.1, 28.95


def obs(lane: int = 1, vx: float = 30.0, surrounding: list[SurroundingVehicle] | None = None,
        y: float | None = None, x: float = 120.0) -> Observation:
    lanes = LaneGeometry(markings_y_m=MARKINGS, ego_lane=lane)
    return Observation(ego=EgoState(x_m=x, y_m=lanes.centre_y_m(lane) if y is None else y, vx_mps=vx,
                                    vy_mps=0.0, ax_mps2=0.0, ay_mps2=0.0),
                       surrounding=surrounding or [], lanes=lanes)


def car(slot: Slot, dx: float, lane_y: float, vx: float, length: float = 4.5) -> SurroundingVehicle:
    return SurroundingVehicle(slot=slot, x_m=120.0 + dx, y_m=lane_y, vx_mps=vx, length_m=length)


def neighbour(maneuver: Action, vx: float = 30.0, dy: float = 0.0, distance: float = 0.1) -> Neighbour:
    """A human window at speed vx [m/s] that moved dy [m] laterally over the 3 s horizon."""
    return Neighbour(distance=distance, maneuver=maneuver,
                     future_dx_m=(vx, 2 * vx, 3 * vx), future_dy_m=(dy * 0.2, dy * 0.6, dy),
                     source="1/2/3", state={"vx_mps": vx})


def plan_json(obs_: Observation, dxs: tuple[float, ...], dys: tuple[float, ...], relative: bool,
              reason: str = "ok") -> str:
    x0, y0 = (0.0, 0.0) if relative else (obs_.ego.x_m, obs_.ego.y_m)
    out = {}
    for k in range(3):
        out[f"t{k + 1}_x"] = round(x0 + dxs[k], 2)
        out[f"t{k + 1}_y"] = round(y0 + dys[k], 2)
    out["reason"] = reason
    return json.dumps(out)


class ScriptedBackend:
    """A backend whose answers (or failures) a test scripts; records the calls."""

    name = "scripted"
    model = "scripted-model"
    def __init__(self, answer: Callable[[LLMTask, list[ChatMessage]], str] | str | LLMError) -> None:
        self.answer = answer
        self.calls: list[tuple[LLMTask, list[ChatMessage]]] = []
        self.answers: list[object] = []  # the answer format of each call

    def generate(self, task: LLMTask, messages: list[ChatMessage], timeout_s: float | None = None,
                 answer: object = None) -> LLMReply:
        self.calls.append((task, messages))
        self.answers.append(answer)
        if isinstance(self.answer, LLMError):
            raise self.answer
        text = self.answer(task, messages) if callable(self.answer) else self.answer
        return LLMReply(text=text, model=self.model, prompt_tokens=100, completion_tokens=20, elapsed_ms=1.0)

    def healthy(self) -> bool:
        return True

    def close(self) -> None:
        return None
