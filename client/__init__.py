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
from client.road import Road

__all__ = [
    "ACTION_ORDER", "Action", "DecideRequest", "DecideResponse", "EgoState", "LaneGeometry",
    "Observation", "PlanRequest", "PlanResponse", "SafetyCheckRequest", "SafetyCheckResponse",
    "Slot", "SurroundingVehicle", "Road",
]

# The typed httpx clients (client.http) and their exception tree (client.errors).
from client.errors import (  # noqa: E402
    ApiError,
    ConnectionFailed,
    HighwayError,
    RequestTimeout,
    ResponseInvalid,
    ServerError,
    TransportError,
    Unauthorized,
    ValidationFailed,
)
from client.http import AsyncHighwayClient, CallInfo, HighwayClient, Readiness, RetryPolicy  # noqa: E402

__all__ += [
    "ApiError", "AsyncHighwayClient", "CallInfo", "ConnectionFailed", "HighwayClient", "HighwayError",
    "Readiness", "RequestTimeout", "ResponseInvalid", "RetryPolicy", "ServerError", "TransportError",
    "Unauthorized", "ValidationFailed",
]
