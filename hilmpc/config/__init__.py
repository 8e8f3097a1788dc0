"""Loading and validating description files (models) and scenario files."""

from hilmpc.config.loader import apply_overrides, load_model, load_scenario, parse_set_value
from hilmpc.config.schema import ModelDescription, Scenario

__all__ = [
    "ModelDescription",
    "Scenario",
    "apply_overrides",
    "load_model",
    "load_scenario",
    "parse_set_value",
]
