"""Redis cache of retrieval results (the k nearest knowledge-base windows of a state).

Key
    ``{prefix}:ret:{kb_version}:k{k}:{maneuver|any}:q{quantum}:{digest}`` where the
    digest is a BLAKE2b hash of the *quantised* normalised feature vector,
    ``round(features / quantum)`` as int64. The knowledge-base version is part of the
    key, so rebuilding the KB never serves stale neighbours.

Quantisation (what it trades)
    Features are normalised (unit std per dimension), so ``quantum`` is a fraction of
    a standard deviation. All states in one cell of side ``quantum`` share the cached
    neighbours of the first state that reached the cell. A larger quantum raises the
    hit rate (a simulator's consecutive ticks land in one cell more often) at the cost
    of accuracy: the neighbours, and their stored distances, are those of a state up
    to ``quantum / 2`` away per dimension, i.e. up to ``quantum / 2 * sqrt(dim)`` in
    L2. A smaller quantum is exact in the limit but only hits on repeated states.
    Two states that straddle a cell boundary miss even when very close.

Value
    Compact JSON (no spaces), one array per neighbour:
    ``[distance, maneuver, [dx_m...], [dy_m...], source, {state}]``. A value read back is
    checked (:func:`decode_neighbours`); one that fails is a miss and is deleted.

Failure
    Every call has short connect/socket timeouts and no retries. On any Redis error
    the cache *bypasses* (the caller searches FAISS directly, status ``bypass``),
    marks itself down and does not touch Redis again for ``retry_s`` seconds; the
    next call after that (or a readiness probe) tries again and, once a read and a write
    work, the cache is up again.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import redis
from redis.backoff import NoBackoff
from redis.retry import Retry

from client.models import Action, CacheStatus
from service.ports import Neighbour
from service.settings import redact_url

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CacheConfig:
    """Tunables of the retrieval cache."""

    url: str = "redis://127.0.0.1:6379/0"
    enabled: bool = True
    ttl_s: int = 3600  # lifetime of an entry [s]
    quantum: float = 0.05  # cell size in normalised-feature units (feature std)
    prefix: str = "highwayllm"
    timeout_s: float = 0.05  # connect and socket timeout of each call [s]
    retry_s: float = 2.0  # after a failure, bypass this long before touching Redis again [s]

    def __post_init__(self) -> None:
        if not self.quantum > 0.0:
            raise ValueError(f"cache quantum must be > 0, got {self.quantum}")
        if self.ttl_s < 1:
            raise ValueError(f"cache ttl_s must be >= 1 s, got {self.ttl_s}")
        if not self.timeout_s > 0.0:
            raise ValueError(f"cache timeout_s must be > 0, got {self.timeout_s}")


def encode_neighbours(neighbours: list[Neighbour]) -> bytes:
    """Neighbours -> compact JSON bytes."""
    rows = [[n.distance, n.maneuver.value, list(n.future_dx_m), list(n.future_dy_m), n.source, n.state]
            for n in neighbours]
    return json.dumps(rows, separators=(",", ":")).encode()


#: Bytes one cached neighbour may take (a real one is ~150: 3+3 floats, a source, a few state values).
MAX_ENTRY_BYTES_PER_NEIGHBOUR = 2048
_MAX_STATE_KEYS = 32
#: Lifetime of the readiness probe's key [ms].
PROBE_TTL_MS = 10_000
_MAX_TEXT = 128


def _finite(v: object, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"{what} must be a finite number, got {v!r}")
    return float(v)


def _text(v: object, what: str) -> str:
    if not isinstance(v, str) or len(v) > _MAX_TEXT:
        raise ValueError(f"{what} must be a string of at most {_MAX_TEXT} characters")
    return v


def _neighbour(row: object, n_future: int) -> Neighbour:
    if not isinstance(row, list) or len(row) != 6:
        raise ValueError("a neighbour must be a list of 6 fields")
    d, m, dx, dy, src, state = row
    futures = []
    for name, values in (("future_dx_m", dx), ("future_dy_m", dy)):
        if not isinstance(values, list) or len(values) != n_future:
            raise ValueError(f"{name} must hold {n_future} numbers")
        futures.append(tuple(_finite(v, name) for v in values))
    if not isinstance(state, dict) or len(state) > _MAX_STATE_KEYS:
        raise ValueError(f"state must be an object of at most {_MAX_STATE_KEYS} numbers")
    distance = _finite(d, "distance")
    if distance < 0.0:
        raise ValueError(f"distance must be >= 0, got {distance}")
    return Neighbour(distance=distance, maneuver=Action(m), future_dx_m=futures[0], future_dy_m=futures[1],
                     source=_text(src, "source"),
                     state={_text(k, "state key"): _finite(v, f"state {k!r}") for k, v in state.items()})


def decode_neighbours(raw: bytes | str, k: int, n_future: int) -> list[Neighbour]:
    """Inverse of :func:`encode_neighbours`; ValueError when the bytes are not such a value for a
    search of ``k`` neighbours with ``n_future`` future positions each.

    Nothing read from Redis is trusted: another version of the service, or anyone who can write
    to an unauthenticated Redis, may have put it there.  So the size, the count, the lengths and
    the finiteness of every number are checked, and a deeply nested value is refused.
    (redis-py types a read as ``bytes | str``; a str, from a client that decodes, is measured in bytes.)
    """
    if isinstance(raw, str):
        raw = raw.encode()
    if len(raw) > MAX_ENTRY_BYTES_PER_NEIGHBOUR * max(1, k):
        raise ValueError(f"malformed cache value: {len(raw)} bytes for at most {k} neighbours")
    try:
        rows = json.loads(raw)
        if not isinstance(rows, list) or len(rows) > k:
            raise ValueError(f"expected a list of at most {k} neighbours")
        return [_neighbour(row, n_future) for row in rows]
    except (TypeError, ValueError, AttributeError, RecursionError) as exc:
        raise ValueError(f"malformed cache value: {exc}") from exc


class RetrievalCache:
    """Read-through cache of ``Retriever.search`` results; thread-safe (sync redis-py client)."""

    def __init__(self, cfg: CacheConfig, clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg
        self._clock = clock
        self._lock = threading.Lock()
        self._down_until = 0.0  # monotonic time before which Redis is not tried
        self._up: bool | None = None  # None = not tried yet
        self._client: redis.Redis | None = None
        # The readiness probe writes and reads a key of this process's own (no race between replicas).
        self._probe_token = secrets.token_hex(8).encode()
        self._probe_key = f"{cfg.prefix}:probe:{self._probe_token.decode()}"
        if cfg.enabled:
            # No retries: a failed call costs at most one timeout, then the cache bypasses.
            self._client = redis.Redis.from_url(
                cfg.url, socket_timeout=cfg.timeout_s, socket_connect_timeout=cfg.timeout_s,
                retry=Retry(NoBackoff(), 0), retry_on_timeout=False, health_check_interval=0)

    # --- state ---------------------------------------------------------------------------
    @property
    def enabled(self) -> bool:
        return self._client is not None

    @property
    def up(self) -> bool:
        """False after a failure until a later call succeeds (True when never tried)."""
        return self._up is not False

    def _failed(self, exc: Exception) -> None:
        with self._lock:
            self._down_until = self._clock() + self.cfg.retry_s
            was_up, self._up = self._up, False
        if was_up is not False:
            log.warning("redis cache unreachable at %s (%s): bypassing for %.1f s between retries",
                        redact_url(self.cfg.url), exc, self.cfg.retry_s)

    def _succeeded(self) -> None:
        with self._lock:
            was_up, self._up = self._up, True
            self._down_until = 0.0
        if was_up is False:
            log.info("redis cache at %s is back", redact_url(self.cfg.url))

    def ping(self) -> bool:
        """Probe Redis now with a write and a read of a key of this process (ignores the retry
        window); updates and returns the up state. A Redis that answers but refuses writes
        (``maxmemory`` with ``noeviction``, a read-only replica) is down: no miss could be stored."""
        if self._client is None:
            return False
        try:
            pipe = self._client.pipeline(transaction=False)  # one round trip
            pipe.set(self._probe_key, self._probe_token, px=PROBE_TTL_MS)
            pipe.get(self._probe_key)
            _, got = pipe.execute()
            if got != self._probe_token:
                raise redis.RedisError("the probe key read back another value")
        except (redis.RedisError, OSError) as exc:
            self._failed(exc)
            return False
        self._succeeded()
        return True

    def ready(self) -> bool:
        """For ``/readyz``: False inside the retry window after a failure (without touching Redis,
        so that a probe flood adds no load to a Redis in trouble), else :meth:`ping`."""
        if self._client is None or self._clock() < self._down_until:
            return False
        return self.ping()

    # --- keys and lookups ---------------------------------------------------------------------
    def key(self, features: np.ndarray, kb_version: str, k: int, maneuver: Action | None) -> str:
        """The cache key of a retrieval (see the module docstring)."""
        f = np.asarray(features, dtype=np.float64)
        if f.ndim != 1 or not np.all(np.isfinite(f)):
            raise ValueError("cache key: features must be a finite 1-D vector")
        cells = np.floor(f / self.cfg.quantum + 0.5).astype(np.int64)
        digest = hashlib.blake2b(cells.tobytes(), digest_size=16).hexdigest()
        m = maneuver.value if maneuver is not None else "any"
        return f"{self.cfg.prefix}:ret:{kb_version}:k{k}:{m}:q{self.cfg.quantum:g}:{digest}"

    def lookup(self, features: np.ndarray, kb_version: str, k: int, maneuver: Action | None,
               search: Callable[[], list[Neighbour]], n_future: int = 3,
               on_invalid: Callable[[], None] | None = None) -> tuple[list[Neighbour], CacheStatus]:
        """Cached neighbours, or ``search()`` stored for next time; never raises on Redis errors.

        A cached value that is not ``k`` or fewer neighbours of ``n_future`` positions each
        (``decode_neighbours``) is a miss: it is deleted (so a failing search cannot leave it
        for the next call), ``on_invalid`` is called (the route counts it) and a fresh search
        replaces it."""
        client = self._client
        if client is None or self._clock() < self._down_until:
            return search(), CacheStatus.BYPASS
        key = self.key(features, kb_version, k, maneuver)
        try:
            raw = client.get(key)
        except (redis.RedisError, OSError) as exc:
            self._failed(exc)
            return search(), CacheStatus.BYPASS
        if raw is not None:
            try:
                neighbours = decode_neighbours(raw, k, n_future)
            except ValueError as exc:
                log.warning("deleting malformed cache entry %s: %s", key, exc)
                if on_invalid is not None:
                    on_invalid()
                try:
                    client.delete(key)
                except (redis.RedisError, OSError) as del_exc:
                    self._failed(del_exc)
                    return search(), CacheStatus.BYPASS
            else:  # a read alone does not make a down cache up again: a write must work too
                return neighbours, CacheStatus.HIT
        neighbours = search()
        try:
            client.set(key, encode_neighbours(neighbours), ex=self.cfg.ttl_s)
        except (redis.RedisError, OSError) as exc:
            # Up only once the read and the write worked: a Redis that reads but refuses writes
            # would otherwise log "is back" and "unreachable" on every lookup.
            self._failed(exc)
        else:
            self._succeeded()
        return neighbours, CacheStatus.MISS

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
