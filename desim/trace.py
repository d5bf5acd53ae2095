"""The event trace: typed frozen records, canonical JSONL, a digest (docs/ARCHITECTURE.md habit 6).

Every record has the simulated time ``t`` (s) and a kind name (``event`` in JSON). Canonical
JSONL: one JSON object a line, keys sorted, no spaces, times (``t`` and fields ending in ``_t``
or ``_s``) rounded to milliseconds and other floats to 6 decimals. The digest is the SHA-256 of
those bytes, so equal digests mean byte-identical traces.

The :class:`Recorder` keeps records in memory (``keep=True``), streams them to a file, and
feeds listeners (the online metrics fold, the twin, the viewer) - any combination.

This module is the trace's one public face: the record types live in
:mod:`desim.trace_records`, the canonical line writers in :mod:`desim.trace_lines`, and both
are re-exported here with :func:`read_trace`, :func:`digest_of` and the :class:`Recorder`.

Format version 2 (:data:`TRACE_FORMAT`): ``run_start`` carries ``trace_format``, the
``allocator``'s name (as the caller told the recorder; empty if it did not) and the
``scenario_digest`` (:func:`desim.scenario.scenario_digest`); the final ``run_end`` carries
``trace_digest``, the SHA-256 of every line before it, so a trace checks itself.
:func:`read_trace` validates every record (:mod:`desim.trace_check`) and raises
:class:`~desim.errors.TraceError` naming the line; a version-1 trace (no ``trace_format``)
still reads, with a note.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path as FsPath
from typing import IO, Any

from desim.trace_lines import _WRITERS, _generic_line, canonical_line
from desim.trace_records import (
    EVENT_TYPES,
    TRACE_FORMAT,
    Assigned,
    ChargeEnd,
    ChargeStart,
    Decided,
    Dropped,
    Fault,
    IdleEnd,
    InspectEnd,
    InspectStart,
    LegEnd,
    LegStart,
    Preempted,
    Repaired,
    Requeued,
    RunEnd,
    RunStart,
    Sync,
    TaskArrived,
    TaskCarried,
    TraceEvent,
)

__all__ = [
    "EVENT_TYPES",
    "TRACE_FORMAT",
    "Assigned",
    "ChargeEnd",
    "ChargeStart",
    "Decided",
    "Dropped",
    "Fault",
    "IdleEnd",
    "InspectEnd",
    "InspectStart",
    "LegEnd",
    "LegStart",
    "Preempted",
    "Recorder",
    "Repaired",
    "Requeued",
    "RunEnd",
    "RunStart",
    "Sync",
    "TaskArrived",
    "TaskCarried",
    "TraceEvent",
    "canonical_line",
    "digest_of",
    "read_trace",
]


def read_trace(path: str | FsPath, check: Any = None) -> Iterator[TraceEvent]:
    """Stream the records of a JSONL trace file, each validated (see :mod:`desim.trace_check`);
    a bad line raises TraceError (a ValueError) naming file and line. ``check``: a
    :class:`desim.trace_check.TraceCheck` to use (its ``notes`` and ``version`` tell what it
    found, e.g. that the trace is of format 1)."""
    from desim.trace_check import TraceCheck

    check = TraceCheck(str(path)) if check is None else check
    with open(path, encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, 1):
            if not line.strip():
                continue
            yield check.feed(line, lineno)
    check.finish()


def digest_of(events: Iterable[TraceEvent]) -> str:
    """SHA-256 hex digest of the canonical JSONL of ``events``."""
    h = hashlib.sha256()
    for ev in events:
        h.update(canonical_line(ev).encode())
        h.update(b"\n")
    return h.hexdigest()


class Recorder:
    """Receives every record of a run; keeps, streams and forwards them.

    ``keep``: hold the records in ``events`` (for metrics, tests). ``path``: stream canonical
    JSONL to that file (flushed on :meth:`close`). ``digest``: keep a running SHA-256.
    Listeners are called with each record as it is emitted.
    """

    _BATCH = 256  # lines written and hashed at a time

    def __init__(
        self,
        keep: bool = True,
        path: str | FsPath | None = None,
        digest: bool = True,
        allocator: str = "",
    ):
        self.keep = keep
        self.allocator = allocator  # written into run_start (trace format 2)
        self.events: list[TraceEvent] = []
        self.count = 0
        self._listeners: list[Callable[[TraceEvent], None]] = []
        # kept open for the whole run (streamed), closed by close()
        self._fh: IO[str] | None = open(path, "w", encoding="utf-8") if path else None  # noqa: SIM115
        self._hash = hashlib.sha256() if digest else None
        # lines written and hashed a batch at a time (one write and one hash update per
        # _BATCH lines instead of one of each per line); flush() empties it
        self._lines: list[str] | None = [] if path or digest else None

    def listen(self, fn: Callable[[TraceEvent], None]) -> None:
        """Call ``fn(record)`` for every record from now on."""
        self._listeners.append(fn)

    def unlisten(self, fn: Callable[[TraceEvent], None]) -> None:
        """Stop calling ``fn`` (no error if it was not listening)."""
        if fn in self._listeners:
            self._listeners.remove(fn)

    def emit(self, event: TraceEvent) -> None:
        """Record ``event``: keep it, write its line, update the digest, call the listeners."""
        kind = type(event)
        write = _WRITERS.get(kind)
        if write is not None and kind is not RunStart and kind is not RunEnd:
            pass  # the common case: a record kind that is neither the first nor the last
        elif isinstance(event, RunStart) and self.allocator and not event.allocator:
            event = dataclasses.replace(event, allocator=self.allocator)
        elif (
            isinstance(event, RunEnd)
            and not event.trace_digest
            and (self._hash is not None or self.keep)
        ):
            event = dataclasses.replace(event, trace_digest=self.digest())
        self.count += 1
        if self.keep:
            self.events.append(event)
        lines = self._lines
        if lines is not None:
            # canonical_line(event), inline (event may have been replaced above: same type)
            lines.append(write(event) if write is not None else _generic_line(event))
            if len(lines) >= self._BATCH:
                self.flush()
        for fn in self._listeners:
            fn(event)

    def flush(self) -> None:
        """Write and hash the lines emitted since the last flush (the file stays open)."""
        lines = self._lines
        if not lines:
            return
        text = "\n".join(lines) + "\n"
        lines.clear()
        if self._fh is not None:
            self._fh.write(text)
        if self._hash is not None:
            self._hash.update(text.encode())

    def digest(self) -> str:
        """Digest of everything emitted so far (requires ``digest=True``)."""
        if self._hash is None:
            return digest_of(self.events)
        self.flush()
        return self._hash.hexdigest()

    def close(self) -> None:
        """Flush and close the trace file (the records stay kept)."""
        self.flush()
        if self._fh is not None:
            self._fh.close()
            self._fh = None


if __name__ == "__main__":  # python -m desim.trace plot TRACE
    from desim.plot import trace_main

    raise SystemExit(trace_main())
