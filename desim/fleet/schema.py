"""Validation against the official VDA 5050 2.0 JSON schemas (vendored, see schemas/PROVENANCE.md)."""

from __future__ import annotations

import json
from functools import cache
from importlib.resources import files
from typing import Any

import jsonschema
from referencing import Registry, Resource

__all__ = ["SCHEMA_OF_TOPIC", "schema_errors", "validate"]

#: VDA 5050 topic suffix -> schema file stem
SCHEMA_OF_TOPIC = {
    "order": "order",
    "instantActions": "instant-actions",
    "state": "state",
    "visualization": "visualization",
    "connection": "connection",
    "factsheet": "factsheet",
}

_BASE = "http://vda-5050-schema.org/v2.0/"


@cache
def _validators() -> dict[str, jsonschema.Draft7Validator]:
    root = files("desim.fleet") / "schemas" / "v2.0"
    docs = {}
    for stem in set(SCHEMA_OF_TOPIC.values()) | {"common"}:
        docs[stem] = json.loads((root / f"{stem}.schema.json").read_text(encoding="utf-8"))
    registry = Registry().with_resources(
        (_BASE + f"{stem}.schema.json", Resource.from_contents(doc)) for stem, doc in docs.items()
    )
    checker = jsonschema.Draft7Validator.FORMAT_CHECKER
    return {
        stem: jsonschema.Draft7Validator(docs[stem], registry=registry, format_checker=checker)
        for stem in SCHEMA_OF_TOPIC.values()
    }


def schema_errors(topic: str, message: Any) -> list[str]:
    """The schema violations of ``message`` (a decoded JSON value) published on a topic ending
    in ``topic`` (``order``, ``state``, ...); empty when valid."""
    stem = SCHEMA_OF_TOPIC[topic]
    return [
        f"{'/'.join(str(p) for p in e.absolute_path) or '<root>'}: {e.message}"
        for e in _validators()[stem].iter_errors(message)
    ]


def validate(topic: str, message: Any) -> None:
    """Raise ``jsonschema.ValidationError`` if ``message`` does not fit the topic's schema."""
    _validators()[SCHEMA_OF_TOPIC[topic]].validate(message)
