"""`python -m berry_edge.cli ...`, the same as the `berry-edge` command."""

import sys

from berry_edge.cli import main

sys.exit(main())
