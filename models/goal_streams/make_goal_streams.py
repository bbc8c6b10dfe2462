#!/usr/bin/env python3
"""Write the example goal streams here (``slide_turn.csv``, ``wander.csv``).

The generator is :mod:`drake_lfd.authoring.goal_streams`; this script runs its ``main`` (``--check``: compare instead of writing).
"""

import sys

from drake_lfd.authoring.goal_streams import main

if __name__ == "__main__":
    sys.exit(main())
