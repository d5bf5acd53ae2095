"""Scripts on top of every package (docs/ARCHITECTURE.md): run as ``python tools/NAME.py``;
importable as ``tools.NAME`` from the repository root (the tests import ``tools.fuzz``)."""
