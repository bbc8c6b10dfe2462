#!/usr/bin/env python3
"""Write ``shelf.sdf`` here: the wall rack of narrow boards for the carried box.

The generator is :mod:`drake_lfd.authoring.shelf_sdf`; this script runs its ``main`` (``--check``: exit non-zero if ``shelf.sdf`` is stale).
"""

import sys

from drake_lfd.authoring.shelf_sdf import main

if __name__ == "__main__":
    sys.exit(main())
