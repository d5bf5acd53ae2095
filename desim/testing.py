"""Mutators of valid inputs for robustness tests (as ``numpy.testing`` is numpy's): each takes
a seeded ``random.Random`` from the caller and returns a changed copy, never touching its
input. ``tools/fuzz.py`` drives them over every input kind; the Hypothesis properties of
``tests/robust`` drive them so that failures shrink.
"""

from __future__ import annotations

import copy
import json
import random
from typing import Any

__all__ = ["JUNK", "forged_state", "mutate_lines", "mutate_text", "mutate_tree"]

#: values a mutated leaf may take: wrong types, extremes, non-finite numbers, odd text
JUNK: list[Any] = [
    True,
    False,
    0,
    -1,
    1,
    2**63,
    -(2**70),
    1e-300,
    -1e-9,
    1e30,
    9.2e18,
    float("inf"),
    float("-inf"),
    float("nan"),
    0.5,
    "",
    "x" * 300,
    "../../etc/passwd",
    "\x00",
    [],
    [1, "a"],
    {},
    {"a": 1},
]


def _leaves(obj: Any, path: tuple = ()) -> list[tuple]:
    out = [path] if path else []
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _leaves(v, (*path, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _leaves(v, (*path, i))
    return out


def mutate_tree(data: Any, rng: random.Random, junk: list[Any] = JUNK) -> Any:
    """A deep copy of a JSON-like tree with 1-3 leaves replaced, deleted, scaled or added."""
    out = copy.deepcopy(data)
    for _ in range(rng.randint(1, 3)):
        paths = _leaves(out)
        if not paths:
            break
        path = rng.choice(paths)
        node = out
        for key in path[:-1]:
            node = node[key]
        key = path[-1]
        old = node[key]
        op = rng.randrange(5)
        number = isinstance(old, int | float) and not isinstance(old, bool)
        if op == 0 and isinstance(node, dict):
            del node[key]
        elif op == 1 and number:
            node[key] = type(old)(old * rng.choice([-1, 0, 2, 10, 1000, 1e6])) + rng.choice([0, 1])
        elif op == 2 and isinstance(node, dict):
            node[f"extra_{rng.randrange(100)}"] = copy.deepcopy(rng.choice(junk))
        else:
            node[key] = copy.deepcopy(rng.choice(junk))
    return out


def mutate_lines(lines: list[str], rng: random.Random) -> list[str]:
    """Drop, duplicate, swap, cut or edit 1-3 lines (JSON lines edited as trees)."""
    out = list(lines)
    for _ in range(rng.randint(1, 3)):
        if not out:
            break
        i = rng.randrange(len(out))
        op = rng.randrange(6)
        if op == 0:
            del out[i]
        elif op == 1:
            out.insert(i, out[rng.randrange(len(out))])
        elif op == 2:
            j = rng.randrange(len(out))
            out[i], out[j] = out[j], out[i]
        elif op == 3:
            out[i] = out[i][: rng.randrange(len(out[i]) + 1)]
        else:
            try:
                obj = json.loads(out[i])
            except ValueError:
                continue
            out[i] = json.dumps(mutate_tree(obj, rng), sort_keys=True, separators=(",", ":"))
    return out


def mutate_text(text: str, rng: random.Random, alphabet: str) -> str:
    """Character edits: replace, insert or delete a few characters, or whole lines."""
    chars = list(text)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(5)
        i = rng.randrange(len(chars) + 1)
        if op == 0 and chars:
            chars[min(i, len(chars) - 1)] = rng.choice(alphabet)
        elif op == 1:
            chars[i:i] = rng.choice(alphabet) * rng.choice([1, 1, 5, 300])
        elif op == 2 and chars:
            del chars[i : i + rng.choice([1, 10, 100])]
        else:
            lines = "".join(chars).split("\n")
            j = rng.randrange(len(lines))
            if op == 3:
                del lines[j]
            else:
                lines.insert(j, rng.choice(["", "height 99999999", "width 0", "map", "@" * 33]))
            chars = list("\n".join(lines))
    return "".join(chars)


def forged_state_dict(
    serial: str,
    x: float,
    y: float,
    header_id: int,
    *,
    manufacturer: str = "gastwin",
    map_id: str = "station",
    timestamp: str | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """A schema-valid VDA 5050 2.0 state of AGV ``manufacturer/serial`` standing idle at
    (``x``, ``y``) on ``map_id``, as a rogue client would publish it (``extra`` overrides any
    field: ``orderId``, ``actionStates``, ``lastNodeSequenceId``, ``errors``...)."""
    from desim.fleet.messages import iso_timestamp

    msg: dict[str, Any] = {
        "headerId": header_id,
        "timestamp": timestamp or iso_timestamp(),
        "version": "2.0.0",
        "manufacturer": manufacturer,
        "serialNumber": serial,
        "orderId": "",
        "orderUpdateId": 0,
        "lastNodeId": "",
        "lastNodeSequenceId": 0,
        "nodeStates": [],
        "edgeStates": [],
        "driving": False,
        "actionStates": [],
        "batteryState": {"batteryCharge": 80.0, "charging": False},
        "operatingMode": "AUTOMATIC",
        "errors": [],
        "safetyState": {"eStop": "NONE", "fieldViolation": False},
        "agvPosition": {
            "x": x,
            "y": y,
            "theta": 0.0,
            "mapId": map_id,
            "positionInitialized": True,
        },
    }
    msg.update(extra)
    return msg


def forged_state(
    serial: str,
    x: float,
    y: float,
    header_id: int,
    *,
    manufacturer: str = "gastwin",
    map_id: str = "station",
    timestamp: str | None = None,
    **extra: Any,
) -> bytes:
    """:func:`forged_state_dict` as the payload a rogue client publishes."""
    return json.dumps(
        forged_state_dict(
            serial,
            x,
            y,
            header_id,
            manufacturer=manufacturer,
            map_id=map_id,
            timestamp=timestamp,
            **extra,
        )
    ).encode()
