#!/usr/bin/env python3
"""The vehicle process of a rallypoint fleet.

`rallypoint up` starts it with the same ``main`` as
    python -m rallypoint.fleet.programs vehicle --brief runs/<run-id>/<process>.json
This file is the readable program for starting one by hand, e.g. on another host:
    python agents/vehicle.py --config SCENARIO --fleet NAME --connect tcp/HOST:7447
The work is in `rallypoint.runtime.vehicle_node`; this file is only its program.
"""

import sys

from rallypoint.fleet.programs import main

if __name__ == "__main__":
    sys.exit(main("vehicle", sys.argv[1:]))
