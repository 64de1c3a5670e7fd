"""vertexpulse: epithelial vertex models with active contraction pulses, on SUNDIALS.

Reproduces and extends Pérez-Verdugo, Reig, Cerda, Concha & Soto, "Modelling of active
contraction pulses in epithelial cells using the vertex model" (arXiv 2106.00824).

The names below are imported when first used (PEP 562), so ``import vertexpulse.cli`` or any
one subpackage does not load the whole model, solver and output stack: the command line's
start-up pays only for what its command needs.
"""

from __future__ import annotations

import importlib

#: Public name -> the module that defines it (imported on first access; even the version and
#: the errors, so that the command line's entry point, :mod:`vertexpulse._entry`, is reached
#: in a few milliseconds and a Ctrl-C at start-up gets its one line).
_LAZY = {
    "__version__": "vertexpulse._meta",
    "provenance": "vertexpulse._meta",
    "provenance_attrs": "vertexpulse._meta",
    "PROVENANCE_PREFIX": "vertexpulse._meta",
    **{name: "vertexpulse.errors" for name in (
        "FitError", "ParameterError", "ReplayError", "SceneError", "SolverError",
        "TissueError", "VertexPulseError")},
    "Topology": "vertexpulse.mesh.topology",
    "VertexModel": "vertexpulse.model.model",
    "PrescribedMotion": "vertexpulse.physics.activity",
    "Protocol": "vertexpulse.physics.activity",
    "Pulse": "vertexpulse.physics.activity",
    "VertexEnergy": "vertexpulse.physics.energy",
    "integrate": "vertexpulse.solve.driver",
    "SolverOptions": "vertexpulse.solve.options",
    "Trajectory": "vertexpulse.solve.result",
    "PeriodicBox": "vertexpulse.space.plane",
    "Plane": "vertexpulse.space.plane",
    "Tissue": "vertexpulse.tissue.tissue",
}

__all__ = [
    "__version__", "provenance", "provenance_attrs", "PROVENANCE_PREFIX", "Tissue", "Topology",
    "Plane", "PeriodicBox", "VertexEnergy", "VertexModel",
    "Protocol", "Pulse", "PrescribedMotion", "SolverOptions", "integrate", "Trajectory",
    "TissueError", "SceneError", "SolverError", "VertexPulseError", "ParameterError",
    "ReplayError", "FitError",
]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'vertexpulse' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
