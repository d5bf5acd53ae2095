"""Validation against the official VDA 5050 JSON schemas of each version gastwin speaks
(2.0, 2.1, 3.0; vendored, see schemas/PROVENANCE.md).

A message is validated against the schemas of its own version: :func:`schema_errors` takes the
version (``2.0.0`` by default), :func:`message_version` finds it from the topic's prefix
(``uagv/v2``, ``uagv/v3``) and the header's ``version``."""

from __future__ import annotations

import json
from functools import cache
from importlib.resources import files
from typing import Any

import jsonschema
from referencing import Registry, Resource

from desim.fleet.versions import DEFAULT_VERSION, VERSIONS, major, schema_dir, version_of_header

__all__ = ["SCHEMA_OF_TOPIC", "message_version", "schema_errors", "topics_of", "validate"]

#: VDA 5050 2.0 topic suffix -> schema file stem (the vendored 2.0 files are vda-5050-cli's)
SCHEMA_OF_TOPIC = {
    "order": "order",
    "instantActions": "instant-actions",
    "state": "state",
    "visualization": "visualization",
    "connection": "connection",
    "factsheet": "factsheet",
}
#: the topics of each version (2.1 and 3.0 files are named by their topic, as upstream)
_TOPICS = {
    "2.0.0": tuple(SCHEMA_OF_TOPIC),
    "2.1.0": tuple(SCHEMA_OF_TOPIC),
    "3.0.0": (*SCHEMA_OF_TOPIC, "zoneSet", "responses"),
}

_BASE = "http://vda-5050-schema.org/v2.0/"


def topics_of(version: str) -> tuple[str, ...]:
    """The topics ``version`` has a schema for."""
    return _TOPICS[version]


@cache
def _validators(version: str = DEFAULT_VERSION) -> dict[str, jsonschema.protocols.Validator]:
    root = files("desim.fleet") / "schemas" / schema_dir(version)
    if version == "2.0.0":
        docs = {}
        for stem in set(SCHEMA_OF_TOPIC.values()) | {"common"}:
            docs[stem] = json.loads((root / f"{stem}.schema.json").read_text(encoding="utf-8"))
        registry = Registry().with_resources(
            (_BASE + f"{stem}.schema.json", Resource.from_contents(doc))
            for stem, doc in docs.items()
        )
        checker = jsonschema.Draft7Validator.FORMAT_CHECKER
        return {
            t: jsonschema.Draft7Validator(docs[stem], registry=registry, format_checker=checker)
            for t, stem in SCHEMA_OF_TOPIC.items()
        }
    out: dict[str, jsonschema.protocols.Validator] = {}
    cls = jsonschema.Draft202012Validator
    for t in _TOPICS[version]:  # self-contained draft 2020-12 documents (#/definitions refs;
        # 3.0.0's zoneSet names the draft by an http:// URI, fixed upstream after 3.0.0)
        doc = json.loads((root / f"{t}.schema.json").read_text(encoding="utf-8"))
        cls.check_schema(doc)
        out[t] = cls(doc, format_checker=cls.FORMAT_CHECKER)
    return out


def message_version(prefix: str, message: Any) -> str | None:
    """The version a message on a topic starting ``prefix`` (``uagv/v2``) is of: its header's
    ``version`` (by major and minor) if that is supported and agrees with the prefix's major
    version; a 2.x message without a usable ``version`` counts as 2.0; else None."""
    head = prefix.rsplit("/", 1)[-1]
    if not (head[:1] == "v" and head[1:].isdigit()):
        return None
    topic_major = int(head[1:])
    found = version_of_header(message.get("version") if isinstance(message, dict) else None)
    if found is not None:
        return found if major(found) == topic_major else None
    return DEFAULT_VERSION if topic_major == 2 else None


def schema_errors(topic: str, message: Any, version: str = DEFAULT_VERSION) -> list[str]:
    """The schema violations of ``message`` (a decoded JSON value) published on a topic ending
    in ``topic`` (``order``, ``state``, ...) of VDA 5050 ``version``; empty when valid."""
    if version not in VERSIONS:
        raise ValueError(f"VDA 5050 version {version!r} is not supported")
    return [
        f"{'/'.join(str(p) for p in e.absolute_path) or '<root>'}: {e.message}"
        for e in _validators(version)[topic].iter_errors(message)
    ]


def validate(topic: str, message: Any, version: str = DEFAULT_VERSION) -> None:
    """Raise ``jsonschema.ValidationError`` if ``message`` does not fit the topic's schema."""
    _validators(version)[topic].validate(message)
