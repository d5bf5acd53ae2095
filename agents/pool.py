"""Worker processes: one way to start them, talk to them, notice that one died, and stop them.

Every pool of the project is built here: the lock-step envs (:class:`agents.vec.ProcessEnvs`)
and the independent rollouts (:class:`agents.rollout.RolloutPool`) as :class:`Workers`, a
fixed set of processes each serving its own object; the imitation's episodes
(:mod:`agents.imitation`), the parallel evaluation (:func:`agents.evaluate.evaluate_parallel`)
and the experiment runner's jobs (:class:`agents.experiments.executors.LocalExecutor`) as a
:class:`TaskPool`, calls of one top-level function, each worker taking the next job when it has
answered the last.

One protocol: a worker builds its object, then answers each ``(method, args)`` message with
``("ok", result)`` or ``("error", traceback)``; ``(None, ())`` stops it. Messages are plain
pickles (:func:`pickle.dumps`, not ``Connection.send``: torch registers reducers that would
share tensors through file descriptors, starting a server thread in this process after which
later workers could no longer fork).

One liveness rule: an answer is awaited on the worker's pipe and its process sentinel at once
(:func:`multiprocessing.connection.wait`); a worker whose process has ended with no answer left
on its pipe is dead. No timeouts: a slow worker is waited for, a dead one never is. Whatever
goes wrong in a worker reaches the caller as one :class:`WorkerError` naming the worker (its
name and pid) and saying how: ``died with exit code N`` (negative: the signal that ended it)
or ``raised:`` and its traceback.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import pickle
import threading
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from multiprocessing import util
from multiprocessing.connection import wait
from typing import Any

__all__ = ["TaskPool", "Worker", "WorkerError", "Workers", "start_method"]

_STOP = (None, ())


class WorkerError(RuntimeError):
    """A worker process died or raised; the message names it (name, pid) and says how."""


def start_method() -> str:
    """ "fork" (quick: the worker inherits the imported modules) where it is available and
    this process runs no other thread (forking a threaded process can deadlock the child on
    a lock some thread held); "spawn" otherwise (about 2.4 s per worker to start)."""
    if "fork" in mp.get_all_start_methods() and threading.active_count() == 1:
        return "fork"
    return "spawn"


def _dumps(obj: Any) -> bytes:
    return pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)


def _serve(
    conn: Any,
    build: Callable[..., Any],
    args: tuple,
    initializer: Callable[[], None] | None,
    ready: bool,
) -> None:
    """A worker's loop: builds its object, says so (when ``ready``), then answers messages."""
    try:
        if initializer is not None:
            initializer()
        try:
            served = build(*args)
        except Exception:
            conn.send_bytes(_dumps(("error", traceback.format_exc())))
            return
        if ready:
            conn.send_bytes(_dumps(("ok", None)))
        while True:
            method, payload = pickle.loads(conn.recv_bytes())
            if method is None:
                return
            try:
                answer = _dumps(("ok", getattr(served, method)(*payload)))
            except Exception:  # the caller raises it as a WorkerError
                answer = _dumps(("error", traceback.format_exc()))
            conn.send_bytes(answer)
    except (EOFError, BrokenPipeError, KeyboardInterrupt):
        pass  # the caller went away or was interrupted: nobody to answer
    finally:
        conn.close()


class Worker:
    """One worker process serving the object ``build(*args)`` (``build`` and ``args``
    picklable; with "spawn", ``build`` a top-level function or class). ``ready``: the worker
    answers once when its object is built (:meth:`receive` that answer before anything else).
    """

    def __init__(
        self,
        name: str,
        build: Callable[..., Any],
        args: tuple = (),
        *,
        context: Any = None,
        initializer: Callable[[], None] | None = None,
        ready: bool = True,
        daemon: bool = True,
    ):
        ctx: Any = context if context is not None else mp.get_context(start_method())
        self.name = name
        self._conn: Any
        self._conn, child = ctx.Pipe()
        self.process = ctx.Process(
            target=_serve, args=(child, build, args, initializer, ready), daemon=daemon, name=name
        )
        self.process.start()
        child.close()
        self._closed = False

    @property
    def pid(self) -> int:
        """The worker's process id."""
        return int(self.process.pid or 0)

    def _dead(self) -> WorkerError:
        self.process.join(timeout=1)
        return WorkerError(
            f"{self.name} (pid {self.pid}) died with exit code {self.process.exitcode}"
        )

    def send_bytes(self, data: bytes) -> None:
        """Send one message already pickled (:meth:`send` pickles it)."""
        try:
            self._conn.send_bytes(data)
        except (BrokenPipeError, OSError):
            raise self._dead() from None

    def send(self, method: str, *args: Any) -> None:
        """Ask the worker's object to call ``method(*args)``; :meth:`receive` gets the answer."""
        self.send_bytes(_dumps((method, args)))

    def ready(self) -> bool:
        """True when an answer (or the worker's end) is waiting, so :meth:`receive` will not block."""
        return bool(wait([self._conn, self.process.sentinel], timeout=0))

    def receive(self) -> Any:
        """The next answer; raises :class:`WorkerError` if the worker died or raised."""
        try:
            wait([self._conn, self.process.sentinel])
            if not self._conn.poll(0):  # the process ended and left no answer
                raise self._dead()
            status, result = pickle.loads(self._conn.recv_bytes())
        except (EOFError, OSError):
            raise self._dead() from None
        if status == "error":
            raise WorkerError(f"{self.name} (pid {self.pid}) raised:\n{result}")
        return result

    def call(self, method: str, *args: Any) -> Any:
        """:meth:`send` and :meth:`receive`."""
        self.send(method, *args)
        return self.receive()

    @property
    def waitable(self) -> list[Any]:
        """What :func:`multiprocessing.connection.wait` watches for this worker."""
        return [self._conn, self.process.sentinel]

    def close(self, timeout: float = 5.0) -> None:
        """Ask the worker to stop, wait ``timeout`` s, then end it (idempotent)."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(BrokenPipeError, OSError):
            self._conn.send_bytes(_dumps(_STOP))
        self.process.join(timeout=timeout)
        self.terminate()

    def terminate(self) -> None:
        """End the worker now (a job it was running is lost)."""
        self._closed = True
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(timeout=5)
        with contextlib.suppress(OSError):
            self._conn.close()


class Workers:
    """A fixed set of workers named ``"{kind} worker {w}"``, worker ``w`` serving
    ``build(*args_of[w])``; built when this returns (or a :class:`WorkerError` says why not).
    """

    def __init__(
        self,
        kind: str,
        build: Callable[..., Any],
        args_of: Sequence[tuple],
        start: str | None = None,
    ):
        ctx = mp.get_context(start or start_method())
        self.workers = [
            Worker(f"{kind} worker {w}", build, args, context=ctx) for w, args in enumerate(args_of)
        ]
        self._closed = False
        try:
            for worker in self.workers:
                worker.receive()
        except BaseException:
            self.close()
            raise

    def __len__(self) -> int:
        return len(self.workers)

    def __getitem__(self, w: int) -> Worker:
        return self.workers[w]

    @property
    def pids(self) -> list[int]:
        """The worker processes' ids, in worker order."""
        return [worker.pid for worker in self.workers]

    def broadcast(self, method: str, *args: Any) -> list[Any]:
        """Every worker calls ``method(*args)`` (one pickling, sent to all, then each answer
        in worker order)."""
        data = _dumps((method, args))
        for worker in self.workers:
            worker.send_bytes(data)
        return [worker.receive() for worker in self.workers]

    def close(self) -> None:
        """Stop every worker (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for worker in self.workers:
            worker.close()

    def __del__(self) -> None:  # an owner that raised still ends its workers
        with contextlib.suppress(Exception):  # interpreter teardown
            self.close()


class _Call:
    """What a task worker serves: calls of one function."""

    def __init__(self, fn: Callable[..., Any]):
        self.fn = fn

    def call(self, *args: Any) -> Any:
        return self.fn(*args)


def _stop_all(workers: list[Worker]) -> None:
    for worker in list(workers):
        worker.close()
    workers.clear()


class TaskPool:
    """Calls of ``fn`` (top-level, so a spawned worker finds it) over up to ``workers``
    processes named ``"{kind} worker {w}"``, started when first needed and kept until
    :meth:`close` (or the ``with`` block's end). The workers are not daemons, as
    :class:`concurrent.futures.ProcessPoolExecutor`'s are not, so a job may start processes of
    its own; they are stopped when this process exits."""

    def __init__(
        self,
        kind: str,
        fn: Callable[..., Any],
        workers: int,
        *,
        start: str | None = None,
        initializer: Callable[[], None] | None = None,
    ):
        if workers < 1:
            raise ValueError(f"workers: {workers} is not a positive number of processes")
        self.kind, self.fn, self.size = kind, fn, workers
        self._start, self._initializer = start, initializer
        self._workers: list[Worker] = []
        self._started = 0
        self._finalizer = util.Finalize(self, _stop_all, args=(self._workers,), exitpriority=10)

    def __enter__(self) -> TaskPool:
        return self

    def __exit__(self, kind: object, *exc: object) -> None:
        self.close(now=kind is not None)

    @property
    def pids(self) -> list[int]:
        """The live workers' process ids."""
        return [worker.pid for worker in self._workers]

    def _new_worker(self) -> Worker:
        ctx = mp.get_context(self._start or start_method())
        worker = Worker(
            f"{self.kind} worker {self._started}",
            _Call,
            (self.fn,),
            context=ctx,
            initializer=self._initializer,
            ready=False,
            daemon=False,
        )
        self._started += 1
        self._workers.append(worker)
        return worker

    def imap_unordered(self, jobs: Iterable[tuple]) -> Iterator[tuple[int, Any]]:
        """``(i, fn(*jobs[i]))`` of every job as it finishes. A dead or raising worker raises
        :class:`WorkerError`; the workers still running jobs then (or when the caller stops
        iterating) are ended, and later calls start new ones."""
        todo = list(enumerate(jobs))[::-1]
        idle = list(self._workers)
        busy: dict[Worker, int] = {}
        try:
            while todo or busy:
                while todo and (idle or len(self._workers) < self.size):
                    worker = idle.pop() if idle else self._new_worker()
                    i, job = todo.pop()
                    worker.send("call", *job)
                    busy[worker] = i
                wait([obj for worker in busy for obj in worker.waitable])
                for worker in sorted(busy, key=busy.__getitem__):
                    if worker.ready():
                        i = busy.pop(worker)
                        yield i, self._answer(worker)
                        idle.append(worker)
        finally:
            for worker in busy:  # a job still running when the caller gave up: end it
                worker.terminate()
                self._workers.remove(worker)

    def _answer(self, worker: Worker) -> Any:
        try:
            return worker.receive()
        except WorkerError:
            if not worker.process.is_alive():
                worker.terminate()
                self._workers.remove(worker)
            raise

    def map(self, jobs: Iterable[tuple]) -> list[Any]:
        """``fn(*job)`` of every job, in job order."""
        out: dict[int, Any] = dict(self.imap_unordered(jobs))
        return [out[i] for i in range(len(out))]

    def close(self, now: bool = False) -> None:
        """Stop the workers: after their current message, or ``now`` (idempotent)."""
        for worker in list(self._workers):
            if now:
                worker.terminate()
            else:
                worker.close()
        self._workers.clear()
