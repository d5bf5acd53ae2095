"""A plugin whose import fails: it is listed as broken, and the others still work."""

raise ImportError("gastwin_example.broken needs a library that is not installed")
