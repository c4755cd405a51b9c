#!/usr/bin/env python3
"""The vehicle process of a rallypoint fleet.

Started by `rallypoint up` as `python agents/vehicle.py --spec runs/<run-id>/<brief>.json`;
by hand on another host:
    python agents/vehicle.py --config SCENARIO --fleet NAME --connect tcp/HOST:7447
The work is in `rallypoint.runtime.vehicle_node`; this file is only its program.
"""

import sys

from rallypoint.runtime.programs import main

if __name__ == "__main__":
    sys.exit(main("vehicle", sys.argv[1:]))
