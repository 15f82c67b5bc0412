"""`python -m nafc_monitor`: the same as the `nafc-monitor` command."""

import sys

from .cli import main

sys.exit(main())
