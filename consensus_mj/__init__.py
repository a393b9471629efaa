"""consensus_mj: DOBC consensus tracking of a time-varying reference on robot teams.

Implements "Consensus Tracking of Multiagent Systems with Time-Varying
Reference State and Exogenous Disturbances" with the corrections listed in
``docs/theory.md``. The public API (``load_scenario``, ``simulate``, ...) is
imported on first use, so that ``consensus-mj --help`` stays fast.
"""

from __future__ import annotations

__version__ = "0.3.0"

from .core.threads import one_blas_thread as _one_blas_thread

_one_blas_thread()  # before numpy loads where it can (core/threads.py says why)

__all__ = [
    "load_scenario",
    "parse_scenario",
    "prepare",
    "execute",
    "execute_batch",
    "simulate",
    "compare",
    "sweep",
    "make_plant",
    "apply_overrides",
    "Prepared",
    "Run",
    "RunResult",
    "RunMetrics",
    "Study",
    "SweepRow",
    "CompareMetrics",
    "Certificate",
    "Scenario",
    "ScenarioError",
    "ConsensusError",
    "BadInput",
    "MissingEnvironment",
    "WriteFault",
    "Interrupted",
    "PlantKind",
    "Robot",
    "Intersample",
    "LawKind",
    "RunStatus",
    "__version__",
]


def __getattr__(name: str):
    if name in __all__ and name != "__version__":
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'consensus_mj' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
