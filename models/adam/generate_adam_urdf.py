#!/usr/bin/env python3
"""Write ``adam.urdf`` here: the ADAM dual-arm robot in primitive geometry.

The generator is :mod:`drake_lfd.authoring.adam_urdf`; this script runs its ``main`` (``--check``: exit non-zero if ``adam.urdf`` is stale).
"""

import sys

from drake_lfd.authoring.adam_urdf import main

if __name__ == "__main__":
    sys.exit(main())
