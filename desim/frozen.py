"""A faster ``__init__`` for the frozen dataclasses the plant makes by the thousand.

A frozen dataclass's generated ``__init__`` sets each field with
``object.__setattr__(self, name, value)`` (its own ``__setattr__`` refuses), a global lookup, an
attribute lookup and a call by name per field: about two microseconds for a trace record of
eight fields, made several times per plant event. :func:`fast_frozen_init` gives the class an
``__init__`` with the same signature (names, order, defaults) that sets the same attributes
through the slots' own descriptors (``__slots__`` classes) or one update of the instance dict
(the others). The class stays frozen (assignment still raises), ``dataclasses.replace``,
equality, hashing, ``repr`` and pickling are the dataclass's own.

Only for plain frozen dataclasses: every field in ``__init__``, no ``default_factory``, no
``__post_init__`` (anything else raises TypeError, so the class keeps the generated one).
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

__all__ = ["fast_frozen_init"]

T = TypeVar("T", bound=type)


def fast_frozen_init(cls: T) -> T:
    """Replace the generated ``__init__`` of frozen dataclass ``cls`` (see the module)."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen:
        raise TypeError(f"{cls.__name__}: not a frozen dataclass")
    if hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__}: has __post_init__")
    fields = dataclasses.fields(cls)
    for f in fields:
        if not f.init or f.default_factory is not dataclasses.MISSING:
            raise TypeError(f"{cls.__name__}.{f.name}: not a plain init field")
    names = [f.name for f in fields]
    scope: dict[str, Any] = {}
    signature = []
    for f in fields:
        if f.default is dataclasses.MISSING:
            signature.append(f.name)
        else:
            scope[f"_default_{f.name}"] = f.default
            signature.append(f"{f.name}=_default_{f.name}")
    slotted = "__dict__" not in dir(cls) and all(
        hasattr(getattr(cls, n, None), "__set__") for n in names
    )
    if slotted:
        for n in names:
            scope[f"_set_{n}"] = getattr(cls, n).__set__  # the slot's member descriptor
        body = [f"        _set_{n}(self, {n})" for n in names] or ["        pass"]
    else:
        items = ", ".join(f"{n!r}: {n}" for n in names)
        body = [f"        self.__dict__.update({{{items}}})"]
    closed = list(scope)
    src = "\n".join(
        [
            f"def _factory({', '.join(closed)}):",
            f"    def __init__(self, {', '.join(signature)}):",
            *body,
            "    return __init__",
        ]
    )
    namespace: dict[str, Any] = {}
    exec(compile(src, f"<fast __init__ of {cls.__name__}>", "exec"), namespace)  # noqa: S102
    init = namespace["_factory"](**scope)
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = vars(cls)["__init__"].__doc__
    type.__setattr__(cls, "__init__", init)
    return cls
