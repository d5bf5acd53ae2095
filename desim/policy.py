"""Allocators: the :class:`Policy` protocol, the registry, and the two simplest policies.

A policy answers a :class:`~desim.decision.Decision` with an action index (docs/ARCHITECTURE.md habit 11).
Policies register by name; other packages extend the registry through the entry-point group
``gastwin.policies``, so ``desim`` never imports them. An entry point names one of:

- a Policy class (``name = "pkg.alloc:FirstValid"``): registered as ``name``, built as
  ``FirstValid(scenario)``, or ``FirstValid()`` if its constructor takes no argument;
- a factory ``f(scenario) -> Policy`` (``name = "pkg.alloc:make_policy"``): registered as
  ``name``;
- a module (``name = "pkg.register"``) that calls :func:`register_policy` or
  :func:`register_lazy` on import, under the names it chooses (how ``agents`` registers its
  allocators: lazily, so that listing them imports neither torch nor OR-Tools).

An allocator may have parameters: a frozen dataclass whose fields are keyword arguments of its
factory, registered with their defaults under its name (``params=``). ``make_policy(name,
scenario, **params)`` checks the names and values against it (a string value, as
``--policy-set KEY=VALUE`` gives, is read as the field's type) and passes every field.

A class's or factory's ``description`` attribute, else the first line of its docstring, is
what ``--list`` shows. A plugin that fails to load, or builds something that is not a Policy,
is listed as such and fails with a PolicyError when asked for; the others work on.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import logging
import types
import typing
from collections.abc import Callable, Iterable, Mapping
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
    "parse_policy_sets",
    "policy_changes",
    "policy_label",
    "register_lazy",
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
    """A registered allocator: its name, what ``--list`` says of it, how to build it, and its
    parameters with their defaults under this name (a frozen dataclass; None: it has none)."""

    name: str
    description: str
    factory: Callable[..., Policy]
    params: Any = None

    def parameters(self) -> dict[str, Any]:
        """The parameters' defaults by name (empty: the allocator takes none)."""
        return dataclasses.asdict(self.params) if self.params is not None else {}


log = logging.getLogger(__name__)

_REGISTRY: dict[str, PolicyInfo] = {}
_ENTRY_POINTS_LOADED = False


def register_policy(name: str, description: str, params: Any = None) -> Callable:
    """Decorator: register a factory ``f(scenario, **params) -> Policy`` (or a class) under
    ``name``; ``params``: its parameters' dataclass with this name's defaults."""

    def wrap(factory: Callable[..., Policy]) -> Callable[..., Policy]:
        _REGISTRY[name] = PolicyInfo(name, description, factory, params)
        return factory

    return wrap


def register_lazy(
    name: str, description: str, target: str, params: Any = None, extra: str | None = None
) -> None:
    """Register ``target`` (``"module:attribute"``, a class or factory) under ``name``
    without importing it: the module loads when the policy is first built (as Gymnasium's
    ``register(id, entry_point="module:Class")``). ``extra``: the install extra that brings
    its libraries, named in the error when one is missing."""
    module, _, attribute = target.partition(":")
    if not module or not attribute:
        raise ValueError(f"target '{target}' is not 'module:attribute'")

    def factory(scenario: Scenario, **values: Any) -> Policy:
        try:
            built = getattr(importlib.import_module(module), attribute)
        except ImportError as err:  # an optional dependency of the allocator is missing
            hint = f"; pip install 'gastwin[{extra}]'" if extra else ""
            raise PolicyError(f"policy '{name}': cannot load {module} ({err}{hint})") from None
        return built(scenario, **values)

    factory.__qualname__ = f"lazy({target})"
    _REGISTRY[name] = PolicyInfo(name, description, factory, params)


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


def make_policy(name: str, scenario: Scenario, **params: Any) -> Policy:
    """Build policy ``name`` for ``scenario`` with ``params`` changed from its defaults;
    unknown names (of policies or parameters) and bad values raise PolicyError naming them."""
    policies = available_policies()
    if name not in policies:
        raise PolicyError(f"policy '{name}': unknown (have: {', '.join(policies)})")
    info = policies[name]
    if info.params is None:
        if params:
            policy_params(info, params)  # raises, naming what was given
        return info.factory(scenario)
    values = policy_params(info, params)
    return info.factory(scenario, **dataclasses.asdict(values))


def policy_changes(name: str, given: Mapping[str, Any]) -> dict[str, Any]:
    """``given`` (``--policy-set`` values, strings or typed) checked against policy ``name``'s
    parameters and read as their types: the changes a run records (sorted by name)."""
    policies = available_policies()
    if name not in policies:
        raise PolicyError(f"policy '{name}': unknown (have: {', '.join(policies)})")
    if not given:
        return {}
    values = policy_params(policies[name], given)
    return {key: getattr(values, key) for key in sorted(given)}


def policy_params(info: PolicyInfo, given: Mapping[str, Any]) -> Any:
    """``info``'s parameters with ``given`` changed (strings read as the field's type), checked
    by the dataclass; a bad name or value raises PolicyError naming ``--policy-set`` and it."""
    if info.params is None:
        raise PolicyError(
            f"--policy-set: policy '{info.name}' takes no parameters (given: {', '.join(given)})"
        )
    hints = typing.get_type_hints(type(info.params))
    known = [f.name for f in dataclasses.fields(info.params)]
    changes = {}
    for key, value in given.items():
        if key not in known:
            raise PolicyError(
                f"--policy-set {key}: policy '{info.name}' has no parameter '{key}' "
                f"(have: {', '.join(known)})"
            )
        changes[key] = _read_value(info.name, key, value, hints[key])
    try:
        return dataclasses.replace(info.params, **changes)
    except (ValueError, TypeError) as err:
        raise PolicyError(f"--policy-set: policy '{info.name}': {err}") from None


_TRUE, _FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off")


def _read_value(policy: str, key: str, value: Any, kind: Any) -> Any:
    """``value`` as field type ``kind`` (int, float, bool, str, or one of them or None)."""
    options = (
        typing.get_args(kind)
        if typing.get_origin(kind) in (types.UnionType, typing.Union)
        else (kind,)
    )
    if not isinstance(value, str):
        if any(_is_instance(value, k) for k in options):
            return value
        raise PolicyError(f"--policy-set {key}: {value!r} is not {_type_text(options)}")
    text = value.strip()
    if type(None) in options and text.lower() in ("none", "null", ""):
        return None
    for k in options:
        if k is bool:
            if text.lower() in _TRUE + _FALSE:
                return text.lower() in _TRUE
        elif k in (int, float):
            try:
                return k(text)
            except ValueError:
                continue
        elif k is str:
            return text
    raise PolicyError(
        f"--policy-set {key}: '{value}' is not {_type_text(options)} (policy '{policy}')"
    )


def _is_instance(value: Any, kind: Any) -> bool:
    if kind is type(None):
        return value is None
    if kind is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, kind)


def _type_text(options: Iterable[Any]) -> str:
    names = {bool: "true or false", int: "an integer", float: "a number", str: "a text"}
    return " or ".join(names.get(k, "none") if k is not type(None) else "none" for k in options)


def parse_policy_sets(items: Iterable[str]) -> dict[str, str]:
    """``--policy-set KEY=VALUE`` items as a dict (a later KEY wins); a malformed item
    raises PolicyError naming it."""
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise PolicyError(f"--policy-set: '{item}' is not KEY=VALUE")
        out[key.strip()] = value
    return out


def policy_label(name: str, params: Mapping[str, Any] | None = None) -> str:
    """The allocator as a trace's ``run_start`` names it: ``name``, and the parameters that
    were set as ``name key=value ...`` (sorted), so a run without any keeps its trace."""
    if not params:
        return name
    return " ".join([name, *(f"{k}={params[k]}" for k in sorted(params))])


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
        """Seed the random choices from ``seed`` (the ``policy`` stream)."""
        self._rng = stream(seed, "policy")

    def act(self, decision: Decision) -> int:
        """A valid action drawn uniformly."""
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
        """Nothing to reset: the rule has no state."""
        pass

    def act(self, decision: Decision) -> int:
        """The greedy rule's task for the deciding robot, else idle."""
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
        """Nothing to reset: the rule has no state."""
        pass

    def act(self, decision: Decision) -> int:
        """The nearest valid task (emergent first), else idle."""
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
