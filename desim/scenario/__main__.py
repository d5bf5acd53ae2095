"""``python -m desim.scenario``: see :mod:`desim.cli`."""

from desim.cli import main

raise SystemExit(main())
