"""Allocators: the :class:`Policy` protocol, the registry, and the two simplest policies.

A policy answers a :class:`~desim.decision.Decision` with an action index (docs/ARCHITECTURE.md habit 11).
Policies register by name; other packages extend the registry through the entry-point group
``gastwin.policies``, so ``desim`` never imports them. An entry point names one of:

- a Policy class (``name = "pkg.alloc:FirstValid"``): registered as ``name``, built as
  ``FirstValid(scenario)``, or ``FirstValid()`` if its constructor takes no argument;
- a factory ``f(scenario) -> Policy`` (``name = "pkg.alloc:make_policy"``): registered as
  ``name``;
- a module (``name = "pkg.register"``) that calls :func:`register_policy` on import, under
  the names it chooses (how ``agents`` registers its allocators).

A class's or factory's ``description`` attribute, else the first line of its docstring, is
what ``--list`` shows. A plugin that fails to load, or builds something that is not a Policy,
is listed as such and fails with a PolicyError when asked for; the others work on.
"""

from __future__ import annotations

import inspect
import logging
import types
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from typing import Any, Protocol, runtime_checkable

import numpy as np

from desim.decision import Decision
from desim.errors import PolicyError
from desim.rng import stream
from desim.scenario import Scenario

__all__ = [
    "GreedyPolicy",
    "Policy",
    "PolicyInfo",
    "RandomPolicy",
    "available_policies",
    "greedy_task",
    "make_policy",
    "register_policy",
]


@runtime_checkable
class Policy(Protocol):
    """What the plant needs of an allocator."""

    def reset(self, seed: int) -> None:
        """Start a new run; all randomness of the policy comes from ``seed``."""

    def act(self, decision: Decision) -> int:
        """An action index that ``decision.mask`` allows."""


@dataclass(frozen=True)
class PolicyInfo:
    name: str
    description: str
    factory: Callable[[Scenario], Policy]


log = logging.getLogger(__name__)

_REGISTRY: dict[str, PolicyInfo] = {}
_ENTRY_POINTS_LOADED = False


def register_policy(name: str, description: str) -> Callable:
    """Decorator: register a factory ``f(scenario) -> Policy`` (or a class) under ``name``."""

    def wrap(factory: Callable[[Scenario], Policy]) -> Callable[[Scenario], Policy]:
        _REGISTRY[name] = PolicyInfo(name, description, factory)
        return factory

    return wrap


def _load_entry_points() -> None:
    global _ENTRY_POINTS_LOADED  # the registry is process-wide by nature, like a plugin table
    if _ENTRY_POINTS_LOADED:
        return
    _ENTRY_POINTS_LOADED = True
    for ep in sorted(entry_points(group="gastwin.policies"), key=lambda e: e.name):
        if ep.name in _REGISTRY:
            continue
        try:
            target = ep.load()  # importing a module registers its policies
        except Exception as err:  # a broken plugin must not break the built-in policies
            log.info("policy plugin '%s' (%s) failed to load: %s", ep.name, ep.value, err)
            _REGISTRY[ep.name] = PolicyInfo(
                ep.name, f"(failed to load: {err})", _broken(ep.name, err)
            )
            continue
        if isinstance(target, types.ModuleType):
            log.debug("policy plugin module %s loaded", ep.value)
        elif callable(target):
            _REGISTRY[ep.name] = PolicyInfo(ep.name, _description(target, ep), _checked(ep, target))
        else:
            bad = PolicyError(f"{ep.value} is a {type(target).__name__}, not a class or factory")
            log.info("policy plugin '%s': %s", ep.name, bad)
            _REGISTRY[ep.name] = PolicyInfo(
                ep.name, f"(failed to load: {bad})", _broken(ep.name, bad)
            )


def _description(target: Any, ep: EntryPoint) -> str:
    text = getattr(target, "description", None)
    if not isinstance(text, str) or not text.strip():
        doc = inspect.getdoc(target) or ""
        text = doc.strip().splitlines()[0] if doc.strip() else f"plugin {ep.value}"
    return text.strip()


def _takes_no_argument(cls: type) -> bool:
    try:
        params = inspect.signature(cls).parameters.values()
    except (TypeError, ValueError):  # a builtin's signature: pass the scenario
        return False
    positional = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    return not any(p.kind in positional or p.kind is p.VAR_POSITIONAL for p in params)


def _checked(ep: EntryPoint, target: Callable[..., Any]) -> Callable[[Scenario], Policy]:
    """A factory that builds the plugin's policy and checks that it is one."""

    def factory(scenario: Scenario) -> Policy:
        no_arg = isinstance(target, type) and _takes_no_argument(target)
        policy = target() if no_arg else target(scenario)
        if not isinstance(policy, Policy):
            raise PolicyError(
                f"policy '{ep.name}': {ep.value} built a {type(policy).__name__}, not a Policy "
                "(it needs reset(seed) and act(decision))"
            )
        return policy

    return factory


def _broken(name: str, err: Exception) -> Callable[[Scenario], Policy]:
    def factory(_scenario: Scenario) -> Policy:
        raise PolicyError(f"policy '{name}' failed to load: {err}")

    return factory


def available_policies() -> dict[str, PolicyInfo]:
    """All registered policies by name (built-in and entry points), sorted."""
    _load_entry_points()
    return dict(sorted(_REGISTRY.items()))


def make_policy(name: str, scenario: Scenario) -> Policy:
    """Build policy ``name`` for ``scenario``; unknown names raise PolicyError listing the known."""
    policies = available_policies()
    if name not in policies:
        raise PolicyError(f"policy '{name}': unknown (have: {', '.join(policies)})")
    return policies[name].factory(scenario)


def best_task(decision: Decision, key: Callable[[int, Any], tuple]) -> int | None:
    """The valid task action of the smallest ``key(slot, candidate)``; None when no task is
    valid."""
    valid = [(key(i, c), i) for i, c in enumerate(decision.candidates) if decision.mask[i]]
    return min(valid)[1] if valid else None


def greedy_task(decision: Decision) -> int | None:
    """Greedy's ranking rule: among the valid task actions, the highest priority, then the
    nearest, then the first in candidate order; None when no task is valid."""
    return best_task(decision, lambda i, c: (-c.priority, c.distance_m, i))


@register_policy("random", "RA: a uniformly random valid action (the paper's random baseline)")
class RandomPolicy:
    """Uniformly random among the valid actions, from the policy's own seeded stream."""

    def __init__(self, scenario: Scenario | None = None):
        self._rng = np.random.default_rng(0)

    def reset(self, seed: int) -> None:
        self._rng = stream(seed, "policy")

    def act(self, decision: Decision) -> int:
        valid = np.flatnonzero(decision.mask)
        return int(valid[self._rng.integers(len(valid))])


@register_policy("greedy", "nearest feasible task of the highest waiting priority; charge if none")
class GreedyPolicy:
    """Among feasible candidates of the highest priority, the nearest (ties: candidate order).

    With no feasible candidate: charge if allowed, else wait. In a preemptive decision it takes
    the nearest feasible alarm.
    """

    def __init__(self, scenario: Scenario | None = None):
        pass

    def reset(self, seed: int) -> None:
        pass

    def act(self, decision: Decision) -> int:
        return task_or_idle(decision, greedy_task(decision))


@register_policy("nearest", "nearest feasible task, alarms first, routine priorities ignored")
class NearestPolicy:
    """Shortest travel first: among feasible candidates the nearest, alarms before routine
    tasks but routine priorities ignored (ties: candidate order). With no feasible candidate:
    charge if allowed, else wait. Under heavy load it completes more tasks than greedy, which
    drives to the nearest task of the *highest* priority however far (docs/heavy_regime.md)."""

    def __init__(self, scenario: Scenario | None = None):
        pass

    def reset(self, seed: int) -> None:
        pass

    def act(self, decision: Decision) -> int:
        return task_or_idle(
            decision, best_task(decision, lambda i, c: (-int(c.emergent), c.distance_m, i))
        )


def task_or_idle(decision: Decision, pick: int | None) -> int:
    """``pick`` if it is a task; with none, charge if allowed, else wait."""
    if pick is not None:
        return pick
    if decision.mask[decision.charge_action]:
        return decision.charge_action
    return decision.wait_action
