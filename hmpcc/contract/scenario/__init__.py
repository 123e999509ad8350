"""Typed, frozen scenario configuration (docs/design.md §8): the contract of the scenario TOML.

Every parameter has exactly one default and one check, declared together on its field
(`config`, with the parsers of `fields`).  `validate` parses a whole scenario and checks what
involves several fields, `resolve` draws the random parts, `io` reads and writes TOML and
applies the command line's overrides (``--set KEY=VALUE``), `plugins` names a user's own
controller or predictor (``package.module:Name``).
"""

from hmpcc.contract.scenario.config import (
    CONTROLLER_KINDS,
    COVERAGE_SCALES,
    ESCAPE_TARGETS,
    PREDICTORS,
    ROBOT_AVOIDANCE,
    SAFETY_MODES,
    STREAM_DENSITY,
    STREAM_HUMANS,
    STREAM_INITIAL,
    STREAM_NOISE,
    STREAM_SENSING,
    Circle,
    Component,
    ControllerConfig,
    DensityConfig,
    EnvironmentConfig,
    HumansConfig,
    RobotsConfig,
    RuntimeConfig,
    Scenario,
    ScenarioError,
    SensingConfig,
    controller_from_table,
    default_input_bounds,
    rng_for,
)
from hmpcc.contract.scenario.fields import Point, Polygon
from hmpcc.contract.scenario.io import (
    builtin_names,
    dump_scenario,
    load_scenario,
    parse_setting,
    scenario_to_dict,
    setting_text,
    with_overrides,
)
from hmpcc.contract.scenario.plugins import (
    PluginError,
    check_dynamics,
    import_reference,
    is_reference,
)
from hmpcc.contract.scenario.resolve import HUMAN_START_MARGIN, resolve
from hmpcc.contract.scenario.validate import check_plugins, scenario_from_dict

__all__ = [
    "CONTROLLER_KINDS",
    "COVERAGE_SCALES",
    "ESCAPE_TARGETS",
    "HUMAN_START_MARGIN",
    "PREDICTORS",
    "SAFETY_MODES",
    "ROBOT_AVOIDANCE",
    "STREAM_DENSITY",
    "STREAM_HUMANS",
    "STREAM_INITIAL",
    "STREAM_NOISE",
    "STREAM_SENSING",
    "Circle",
    "Component",
    "ControllerConfig",
    "DensityConfig",
    "EnvironmentConfig",
    "HumansConfig",
    "PluginError",
    "Point",
    "Polygon",
    "RobotsConfig",
    "RuntimeConfig",
    "Scenario",
    "ScenarioError",
    "SensingConfig",
    "builtin_names",
    "check_dynamics",
    "check_plugins",
    "controller_from_table",
    "default_input_bounds",
    "dump_scenario",
    "import_reference",
    "is_reference",
    "load_scenario",
    "parse_setting",
    "resolve",
    "rng_for",
    "scenario_from_dict",
    "scenario_to_dict",
    "setting_text",
    "with_overrides",
]
