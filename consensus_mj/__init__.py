"""consensus_mj: DOBC consensus tracking of a time-varying reference on robot teams.

Implements "Consensus Tracking of Multiagent Systems with Time-Varying
Reference State and Exogenous Disturbances" (see ``shared/paper``), with the
corrections listed in its NOTES.md.
"""

from .api import load_scenario, simulate
from .sim.loop import RunResult
from .spec.scenario import Scenario, ScenarioError

__all__ = ["load_scenario", "simulate", "RunResult", "Scenario", "ScenarioError"]
__version__ = "0.1.0"
