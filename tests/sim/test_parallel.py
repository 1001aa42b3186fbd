"""sim.parallel and sim.journal: the same results in the same order on a process pool, nothing
finished lost when a worker dies, a re-run that resumes."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from sim.journal import Journal
from sim.parallel import Parallelism, WorkerDied, check_ray_address, run_resumable, run_tasks


@dataclass(frozen=True)
class Square:
    """Worker factory: task n -> (n * n, worker pid); dies (os._exit) on the task ``die_on``."""

    die_on: int | None = None

    def __call__(self, index: int):  # noqa: ANN204 - the runner
        def run(n: int) -> tuple[int, int]:
            if n == self.die_on:
                time.sleep(0.3)  # let the other worker finish its tasks first
                os._exit(3)
            return n * n, os.getpid()

        return run


def test_a_pool_gives_the_results_in_task_order_from_several_processes() -> None:
    tasks = list(range(12))
    seen: list[int] = []
    out = run_tasks(Square(), tasks, Parallelism(workers=2), on_result=lambda i, r: seen.append(i))
    assert [r for r, _ in out] == [n * n for n in tasks]
    assert sorted(seen) == tasks
    assert os.getpid() not in {pid for _, pid in out}  # not run here
    here = run_tasks(Square(), tasks, Parallelism(workers=1))
    assert [r for r, _ in here] == [r for r, _ in out] and {pid for _, pid in here} == {os.getpid()}


def test_a_dead_worker_loses_no_finished_task_and_a_rerun_resumes(tmp_path: Path) -> None:
    tasks = [0, 1, 2, 3, 99]
    journal: Journal[tuple[int, int]] = Journal(tmp_path, {"test": "resume"})
    with pytest.raises(WorkerDied, match="worker process died"):
        run_resumable(Square(die_on=99), tasks, Parallelism(workers=2), journal, progress=False)
    kept = journal.load()
    assert kept and 4 not in kept and all(kept[i][0] == tasks[i] ** 2 for i in kept)
    # The re-run (the bad task fixed) runs only what is missing: the pids show who ran what.
    again = run_resumable(Square(), tasks, Parallelism(workers=1), journal, progress=False)
    assert [r for r, _ in again] == [n * n for n in tasks]
    assert {i for i, (_, pid) in enumerate(again) if pid == os.getpid()} == set(range(5)) - set(kept)


def test_another_key_or_fresh_starts_over(tmp_path: Path) -> None:
    a: Journal[int] = Journal(tmp_path, {"seed": 1})
    a.save(0, 42)
    assert Journal(tmp_path, {"seed": 1}).load() == {0: 42}
    assert Journal(tmp_path, {"seed": 2}).load() == {}
    assert Journal(tmp_path, {"seed": 1}, fresh=True).load() == {}


def test_a_truncated_journal_file_is_redone(tmp_path: Path) -> None:
    j: Journal[int] = Journal(tmp_path, {"k": 1})
    j.save(0, 1)
    j.save(1, 2)
    (j.dir / "000001.pkl").write_bytes(b"\x80\x05trunc")
    assert j.load() == {0: 1}


def test_bad_parallel_settings_are_refused_with_the_option_named() -> None:
    with pytest.raises(ValueError, match="--workers must be at least 1"):
        Parallelism(workers=0)
    with pytest.raises(ValueError, match="no Ray cluster answers at 127.0.0.1:1"):
        check_ray_address("127.0.0.1:1")
    with pytest.raises(ValueError, match="not auto, local or HOST:PORT"):
        check_ray_address("somewhere")
