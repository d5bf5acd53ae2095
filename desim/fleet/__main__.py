import sys

from desim.fleet.cli import main

sys.exit(main())
