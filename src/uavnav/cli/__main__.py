"""``python -m uavnav.cli``: the `uavnav` command."""

import sys

from uavnav.cli.main import main

sys.exit(main())
