"""Scenario files: TOML loading, schema validation and the resolved, frozen dataclasses.

``load_scenario("configs/paper-leaderless.toml")`` returns a :class:`Scenario` with every
default filled in and all randomness drawn; bad input raises :class:`ConfigError` with a
one-line message naming the file, the dotted key and what was expected.
"""

from rallypoint.scenario.errors import ConfigError
from rallypoint.scenario.load import (
    load_scenario,
    scenario_from_dict,
    scenario_to_dict,
    scenario_to_toml,
)
from rallypoint.scenario.schema import (
    CriteriaSpec,
    DesignSpec,
    DisturbanceSpec,
    GraphSpec,
    InitialSpec,
    LeaderSpec,
    LinkImpairment,
    NetworkSpec,
    Outage,
    RerunSpec,
    Scenario,
    TimingSpec,
    VehicleSpec,
    ZenohSpec,
)

__all__ = [
    "ConfigError",
    "CriteriaSpec",
    "DesignSpec",
    "DisturbanceSpec",
    "GraphSpec",
    "InitialSpec",
    "LeaderSpec",
    "LinkImpairment",
    "NetworkSpec",
    "Outage",
    "RerunSpec",
    "Scenario",
    "TimingSpec",
    "VehicleSpec",
    "ZenohSpec",
    "load_scenario",
    "scenario_from_dict",
    "scenario_to_dict",
    "scenario_to_toml",
]
