"""Convex-relaxation MPC toolkit: track a reference among obstacles with IPOPT, OSQP or DP, side by side."""

from .cost import TrackingCost
from .registry import make_controller
from .scenario import Scenario, ScenarioError, load_scenario, scenario_from_dict
from .simulate import RunResult, simulate

__all__ = [
    "Scenario",
    "ScenarioError",
    "TrackingCost",
    "RunResult",
    "load_scenario",
    "make_controller",
    "scenario_from_dict",
    "simulate",
]
__version__ = "0.2.0"
