"""Episodes on a real local Ray cluster: a head and a worker node started as separate processes
on loopback (``ray start``), the experiment run through it, the results equal to the sequential run."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

pytest.importorskip("ray", reason="Ray is the scale extra: pip install -e '.[scale]'")

from sim.data.highd import read_folder  # noqa: E402
from sim.data.sample import HELDOUT_IDS, SAMPLE_DIR  # noqa: E402
from sim.episode import EpisodeConfig  # noqa: E402
from sim.experiment.modes import Mode  # noqa: E402
from sim.experiment.runner import ExperimentConfig, run_experiment  # noqa: E402
from sim.parallel import Parallelism, run_tasks  # noqa: E402

pytestmark = pytest.mark.slow
RAY = str(Path(sys.executable).with_name("ray"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """``ray start --head`` and ``ray start --address`` (a second node) on loopback: the GCS address."""
    port = _free_port()
    temp = tmp_path_factory.mktemp("ray")
    # Ray >= 2.61 authenticates every node and driver with one shared token (on by default).
    token = secrets.token_hex(16)
    os.environ["RAY_AUTH_TOKEN"] = token  # this process is the driver
    os.environ["RAY_ADDRESS"] = f"127.0.0.1:{port}"  # what --ray auto connects to
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_DISABLE_DOCKER_CPU_WARNING": "1",
           # the workers import the project as this interpreter does
           "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    common = ["--num-cpus", "1", "--disable-usage-stats", "--object-store-memory", str(200 * 2**20)]
    subprocess.run([RAY, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(port),
                    "--include-dashboard", "false", "--temp-dir", str(temp), *common],
                   check=True, env=env, capture_output=True, text=True, timeout=180)
    try:
        subprocess.run([RAY, "start", "--address", f"127.0.0.1:{port}", "--node-ip-address", "127.0.0.1", *common],
                       check=True, env=env, capture_output=True, timeout=180)
        yield f"127.0.0.1:{port}"
    finally:
        import ray

        ray.shutdown()
        subprocess.run([RAY, "stop", "--force"], env=env, capture_output=True, timeout=120)
        shutil.rmtree(temp, ignore_errors=True)
        del os.environ["RAY_AUTH_TOKEN"], os.environ["RAY_ADDRESS"]


def test_an_experiment_with_ray_auto_on_a_two_node_cluster_equals_the_sequential_run(cluster: str) -> None:
    import ray

    recordings = read_folder(SAMPLE_DIR, list(HELDOUT_IDS))
    config = ExperimentConfig(modes=(Mode.IDM, Mode.MOBIL), episodes=3, seed=2,
                              episode=EpisodeConfig(max_time_s=15.0), figures=False)
    sequential = run_experiment(recordings, config, None)
    on_ray = run_experiment(recordings, config, None, Parallelism(workers=2, ray="auto"))  # --ray auto
    assert len(ray.nodes()) == 2 and all(n["Alive"] for n in ray.nodes())  # head + worker node
    assert [(r.mode, r.recording_id, r.ego_id) for r in on_ray] == \
        [(r.mode, r.recording_id, r.ego_id) for r in sequential]
    # as text: NaN (no leader, no TTC) equals itself there
    assert [json.dumps(r.metrics.as_dict(), default=str) for r in on_ray] == \
        [json.dumps(r.metrics.as_dict(), default=str) for r in sequential]


@dataclass(frozen=True)
class WhereAmI:
    """Worker factory: each task answers the Ray node it ran on."""

    def __call__(self, index: int):  # noqa: ANN204
        import ray

        return lambda task: ray.get_runtime_context().get_node_id()


def test_the_tasks_run_on_both_nodes(cluster: str) -> None:
    # One CPU per node and one per actor: the two actors are on different nodes.
    nodes = run_tasks(WhereAmI(), list(range(8)), Parallelism(workers=2, ray=cluster))
    assert len(set(nodes)) == 2
