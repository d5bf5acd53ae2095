"""The plant's error types: each message names the file, line or field and what was expected."""

from __future__ import annotations


class ScenarioError(ValueError):
    """A scenario (file, field, map or layout) that cannot be run.

    The message is one line, naming the file and/or field, so the command line can print it
    as is and exit with status 2.
    """


class SnapshotError(ValueError):
    """A snapshot whose fields are inconsistent (battery above capacity, a task in two places...)."""


class PolicyError(ValueError):
    """An unknown policy name, or a policy that answered a decision with a masked action."""


class TraceError(ValueError):
    """A trace file that is not a valid trace: the message names the file and line and what
    is wrong (a bad record, a reference to a task or robot that does not exist, time running
    back, a digest that does not match)."""
