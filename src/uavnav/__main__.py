"""``python -m uavnav``: the ``uavnav`` command."""

import sys

from uavnav.cli import main

sys.exit(main())
