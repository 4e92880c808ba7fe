"""``python -m uavnav.cli``: the ``uavnav`` command."""

import sys

from uavnav.cli import main

sys.exit(main())
