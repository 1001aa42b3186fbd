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

# The typed httpx clients and their exception tree (see client.http's docstring).
from client.http import (  # noqa: E402
    ApiError,
    AsyncHighwayClient,
    CallInfo,
    ConnectionFailed,
    HighwayClient,
    HighwayError,
    Readiness,
    RequestTimeout,
    ResponseInvalid,
    RetryPolicy,
    ServerError,
    TransportError,
    Unauthorized,
    ValidationFailed,
)

__all__ += [
    "ApiError", "AsyncHighwayClient", "CallInfo", "ConnectionFailed", "HighwayClient", "HighwayError",
    "Readiness", "RequestTimeout", "ResponseInvalid", "RetryPolicy", "ServerError", "TransportError",
    "Unauthorized", "ValidationFailed",
]
