#!/usr/bin/env python3
"""The leader process of a rallypoint fleet.

`rallypoint up` starts it with the same ``main`` as
    python -m rallypoint.fleet.programs leader --brief runs/<run-id>/<process>.json
This file is the readable program for starting one by hand, e.g. on another host:
    python agents/leader.py --config SCENARIO --fleet NAME --connect tcp/HOST:7447
The work is in `rallypoint.runtime.leader_node`; this file is only its program.
"""

import sys

from rallypoint.fleet.programs import main

if __name__ == "__main__":
    sys.exit(main("leader", sys.argv[1:]))
