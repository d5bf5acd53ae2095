"""The one exception type of the planning package."""

from __future__ import annotations


class MapFormatError(ValueError):
    """A map or scenario file (or string) is malformed.

    ``path`` names the file (or ``"<string>"``/``"<memory>"``), ``line`` is the 1-based line
    number or ``None`` when the problem is not tied to one line. ``str(e)`` is the one-line
    message ``"{path}:{line}: {what}"`` that the command line prints.
    """

    def __init__(self, path: object, line: int | None, what: str) -> None:
        self.path = str(path)
        self.line = line
        self.what = what
        where = self.path if line is None else f"{self.path}:{line}"
        super().__init__(f"{where}: {what}")

    def __reduce__(self):  # keep pickling (multiprocessing, pytest-xdist) working
        return (type(self), (self.path, self.line, self.what))


EXCERPT_CHARS = 40


def excerpt(text: str, limit: int = EXCERPT_CHARS) -> str:
    """A short, escaped, quoted excerpt of a line of an input file for an error message: a
    file named by mistake (a key, a password file) is never echoed whole."""
    shown = repr(text[:limit])
    return shown + (f"... ({len(text)} characters)" if len(text) > limit else "")
