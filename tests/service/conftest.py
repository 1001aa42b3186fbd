"""Fixtures of the service tests: real Redis servers, observations, a small knowledge base.

Nothing here is autouse, so the sub-folders (retrieval/, policy/, llm/) are unaffected.
"""

from __future__ import annotations

import copy
import shutil
import signal
import socket
import subprocess
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest
import redis

if TYPE_CHECKING:
    from service.settings import Settings
    from sim.data.highd import Recording

#: A JSON request body.
Body = dict[str, Any]
#: ``make_settings(**overrides)``: settings of a test app.
MakeSettings = Callable[..., "Settings"]

REDIS_6379_URL = "redis://127.0.0.1:6379/0"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class RedisServer:
    """A redis-server of our own on a free port, which a test may stop and restart."""

    def __init__(self, workdir: Path, password: str | None = None) -> None:
        binary = shutil.which("redis-server")
        if binary is None:
            pytest.fail("redis-server is not installed (scripts/redis.sh installs Debian's redis-server)")
        self.binary = binary
        self.port = free_port()
        self.workdir = workdir
        self.password = password  # requirepass when set
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        auth = f":{self.password}@" if self.password else ""
        return f"redis://{auth}127.0.0.1:{self.port}/0"

    def start(self) -> None:
        auth = ["--requirepass", self.password] if self.password else []
        self.proc = subprocess.Popen(
            [self.binary, "--port", str(self.port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no",
             *auth, "--dir", str(self.workdir), "--logfile", str(self.workdir / "redis.log")],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        client = redis.Redis(port=self.port, password=self.password, socket_timeout=0.2, socket_connect_timeout=0.2)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            try:
                if client.ping():
                    client.close()
                    return
            except redis.RedisError:
                time.sleep(0.02)
        raise RuntimeError(f"redis-server on port {self.port} did not start; see {self.workdir / 'redis.log'}")

    def pause(self) -> None:
        """Freeze the server (SIGSTOP): connections hang, as with a stalled Redis."""
        if self.proc is not None:
            self.proc.send_signal(signal.SIGSTOP)

    def resume(self) -> None:
        if self.proc is not None:
            self.proc.send_signal(signal.SIGCONT)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)  # a paused server cannot act on SIGTERM
            self.proc.terminate()
            self.proc.wait(timeout=10)
        self.proc = None


@pytest.fixture
def redis_server(tmp_path: Path) -> Iterator[RedisServer]:
    """A started redis-server of the test's own, stopped at the end."""
    server = RedisServer(tmp_path)
    server.start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture
def redis_6379() -> str:
    """The machine's Redis on 127.0.0.1:6379 (CI starts one): fail loudly when it does not answer."""
    client = redis.Redis.from_url(REDIS_6379_URL, socket_timeout=0.5, socket_connect_timeout=0.5)
    try:
        client.ping()
    except redis.RedisError as exc:
        pytest.fail(f"no Redis on 127.0.0.1:6379 ({exc}); start one with `bash scripts/redis.sh`")
    finally:
        client.close()
    return REDIS_6379_URL


@pytest.fixture
def cache_prefix() -> str:
    """A key prefix of the test's own, so that tests never see each other's entries."""
    return f"test-{uuid.uuid4().hex[:12]}"


@pytest.fixture
def closed_port_url() -> str:
    """A Redis URL on a port where nothing listens (connection refused)."""
    return f"redis://127.0.0.1:{free_port()}/0"


# --- a small real knowledge base and app settings ----------------------------------------


@pytest.fixture(scope="session")
def kb_recording() -> Recording:
    """The recording the test KB is built from: the shipped sample's first recording, else a synthetic one."""
    from sim.data.highd import read_recording

    try:
        from sim.data.sample import sample_recordings

        return read_recording(sample_recordings("train")[0])
    except (ImportError, FileNotFoundError):
        from tests.synth_recording import write_synthetic_recording

        folder = write_synthetic_recording(Path(tempfile.mkdtemp(prefix="hwllm-synth-")))
        return read_recording(folder, 1)


@pytest.fixture(scope="session")
def kb_dir(kb_recording: Recording, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real knowledge base (FAISS indexes + metadata) saved in a session folder."""
    from service.retrieval.kb import KBConfig
    from service.retrieval.windows import WindowConfig
    from training.kb import build_knowledge_base

    kb = build_knowledge_base([kb_recording], KBConfig(window=WindowConfig(stride_frames=5)), progress=False)
    return kb.save(tmp_path_factory.mktemp("kb") / "kb")


@pytest.fixture
def make_settings(kb_dir: Path, cache_prefix: str) -> MakeSettings:
    """Settings for a test app: the session KB, backend none, Redis on 6379, a per-test key prefix."""
    from service.settings import Settings

    def make(**overrides: object) -> Settings:
        values: dict[str, Any] = {"kb_dir": kb_dir, "llm_backend": "none", "cache_prefix": cache_prefix,
                                  "redis_url": REDIS_6379_URL}
        values.update(overrides)
        return Settings(**values)

    return make


@pytest.fixture
def example_body() -> Body:
    """A valid request body: the contract's own example observation (lane 1 of 3)."""
    from client.models import DecideRequest

    extra: Any = DecideRequest.model_config["json_schema_extra"]
    return copy.deepcopy(extra["examples"][0])
