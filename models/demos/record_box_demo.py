#!/usr/bin/env python3
"""Record the scripted dual-arm box-carry demonstrations here (``box_demo*.csv`` and ``.yaml``).

The generator is :mod:`drake_lfd.systems.demo_recording`; this script runs its ``main`` (``--help`` lists the seed, tag and slot).
"""

import sys

from drake_lfd.systems.demo_recording import main

if __name__ == "__main__":
    sys.exit(main())
