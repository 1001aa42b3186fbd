"""HighwayLLM client: the wire contract (``client.models``) and a typed httpx client."""

from client.models import (
    ACTION_ORDER,
    Action,
    DecideRequest,
    DecideResponse,
    EgoState,
    LaneGeometry,
    Observation,
    PlanRequest,
    PlanResponse,
    SafetyCheckRequest,
    SafetyCheckResponse,
    Slot,
    SurroundingVehicle,
)

__all__ = [
    "ACTION_ORDER", "Action", "DecideRequest", "DecideResponse", "EgoState", "LaneGeometry",
    "Observation", "PlanRequest", "PlanResponse", "SafetyCheckRequest", "SafetyCheckResponse",
    "Slot", "SurroundingVehicle",
]
