"""``python -m web_viewer``: see :mod:`web_viewer.cli`."""

from web_viewer.cli import main

raise SystemExit(main())
