#!/usr/bin/env python3
"""The dashboard process of a rallypoint fleet: everything the fleet publishes, into Rerun.

`rallypoint up` starts it with the same ``main`` as
    python -m rallypoint.fleet.programs dashboard --brief runs/<run-id>/<process>.json
This file is the readable program for starting one by hand, e.g. on another host
(streams to a viewer there, or saves a file):
    python agents/dashboard.py --config SCENARIO --fleet NAME --connect tcp/HOST:7447 --rerun serve
The work is in `rallypoint.dashboard.node`; this file is only its program.
"""

import sys

from rallypoint.fleet.programs import main

if __name__ == "__main__":
    sys.exit(main("dashboard", sys.argv[1:]))
