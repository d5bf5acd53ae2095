"""The one worker pool (agents.pool): a worker killed mid-run, or one that raises, is a
WorkerError naming it, in every kind of pool (lock-step envs, independent rollouts, task
pools), never a hang. The harness bounds every test with an alarm: a hang fails the test
with a TimeoutError instead of stopping the suite; no assertion is about time."""

from __future__ import annotations

import operator
import os
import signal
from collections.abc import Iterator

import numpy as np
import pytest

from agents.experiments.executors import _init_worker
from agents.pool import TaskPool, WorkerError, Workers
from agents.ppo import Args, env_specs
from agents.vec import LocalEnvs, ProcessEnvs

KILLED = r"died with exit code -9"


@pytest.fixture(autouse=True)
def deadline() -> Iterator[None]:
    """A hang in these tests raises TimeoutError after 120 s (harness, not an assertion)."""

    def expire(*_: object) -> None:
        raise TimeoutError("the pool hung")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(120)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def _specs(n: int = 2):
    args = Args(scenario="tiny", num_envs=n, progress=False, tensorboard=False)
    return env_specs(args, "physical", "cost", n)


def test_process_envs_step_as_local_ones():
    specs = _specs()
    local, remote = LocalEnvs(specs), ProcessEnvs(specs, 2)
    try:
        assert len(remote.worker_pids) == 2
        for a, b in zip(local.reset([0, 1], [5, 6]), remote.reset([0, 1], [5, 6]), strict=True):
            assert np.array_equal(a, b)
        for _ in range(5):
            actions = np.argmax(local.masks(), axis=1)
            assert np.array_equal(local.masks(), remote.masks())
            for a, b in zip(local.step(actions), remote.step(actions), strict=True):
                assert np.array_equal(a.obs, b.obs) and a.reward == b.reward
    finally:
        remote.close()


def test_a_lock_step_worker_killed_mid_run_is_a_worker_error():
    envs = ProcessEnvs(_specs(), 2)
    try:
        envs.reset([0, 1], [5, 6])
        envs.step(np.argmax(envs.masks(), axis=1))
        os.kill(envs.worker_pids[1], signal.SIGKILL)
        with pytest.raises(WorkerError, match=rf"env worker 1 \(pid \d+\) {KILLED}"):
            envs.step(np.argmax(envs.masks(), axis=1))
    finally:
        envs.close()


def test_a_lock_step_worker_that_raises_is_a_worker_error_with_its_traceback():
    workers = Workers("env", LocalEnvs, [(_specs(),)])
    try:
        workers[0].call("reset_with_masks", [0, 1], [5, 6], None)
        with pytest.raises(WorkerError, match=r"(?s)env worker 0 \(pid \d+\) raised:.*IndexError"):
            workers[0].call("snapshots", [7])  # no env 7
        assert len(workers[0].call("snapshots", [1])) == 1  # the worker is still there
    finally:
        workers.close()


class _Fails:
    def __init__(self) -> None:
        raise ValueError("cannot build this")


def test_a_worker_that_cannot_build_its_object_says_why():
    with pytest.raises(WorkerError, match=r"(?s)probe worker 0 .* raised:.*cannot build this"):
        Workers("probe", _Fails, [()])


def test_the_task_pool_answers_in_job_order():
    with TaskPool("probe", pow, 2) as pool:
        assert pool.map([(2, k) for k in range(9)]) == [2**k for k in range(9)]
        assert len(pool.pids) == 2
        assert pool.map([(3, 2)]) == [9]  # the same workers serve the next call


@pytest.mark.parametrize("start", ["fork", "spawn"])
def test_a_task_worker_killed_mid_job_is_a_worker_error(start):
    """The runner's configuration (spawn, its initializer) and the imitation's (fork)."""
    init = _init_worker if start == "spawn" else None
    jobs = [(abs, -1), (signal.raise_signal, signal.SIGKILL), (abs, -2)]
    with TaskPool("probe", operator.call, 2, start=start, initializer=init) as pool:
        with pytest.raises(WorkerError, match=rf"probe worker \d \(pid \d+\) {KILLED}"):
            pool.map(jobs)
        assert pool.map([(abs, -3)] * 3) == [3, 3, 3]  # a new worker takes the dead one's place


def test_a_task_that_raises_is_a_worker_error_with_its_traceback():
    with TaskPool("probe", int, 1) as pool:
        with pytest.raises(WorkerError, match=r"(?s)probe worker 0 .* raised:.*ValueError"):
            pool.map([("7",), ("x",)])
        assert pool.map([("8",)]) == [8]  # the worker that raised is still there


def test_a_task_pool_left_early_ends_the_jobs_still_running():
    pool = TaskPool("probe", operator.call, 2)
    try:
        jobs = iter(pool.imap_unordered([(abs, -1), (signal.pause,)]))
        assert next(jobs) == (0, 1)
        assert len(pool.pids) == 2
        jobs.close()  # the caller gives up while signal.pause still runs
        assert len(pool.pids) == 1  # that worker is ended, the idle one kept
        assert pool.map([(abs, -4), (abs, -5)]) == [4, 5]
    finally:
        pool.close()


@pytest.mark.slow
def test_imitation_collects_the_same_episodes_in_worker_processes(tmp_path):
    """The imitation's task pool: every episode is seeded, so 2 workers learn what 1 does."""
    from agents.imitation import ImitationArgs, train_imitation

    def history(workers: int) -> list[dict[str, float]]:
        args = ImitationArgs(
            scenario="tiny",
            teacher="nearest",
            episodes=3,
            rounds=2,
            horizon_slots=20,
            epochs=1,
            workers=workers,
            out=str(tmp_path / f"w{workers}"),
        )
        rows = train_imitation(args, progress=False).history
        return [{k: v for k, v in row.items() if k != "seconds"} for row in rows]

    assert history(2) == history(1)
