"""vertexpulse: epithelial vertex models with active contraction pulses, on SUNDIALS.

Reproduces and extends Pérez-Verdugo, Reig, Cerda, Concha & Soto, "Modelling of active
contraction pulses in epithelial cells using the vertex model" (arXiv 2106.00824).
"""

from vertexpulse._meta import PROVENANCE_PREFIX, __version__, provenance, provenance_attrs
from vertexpulse.errors import (FitError, ParameterError, ReplayError, SceneError, SolverError,
                                TissueError, VertexPulseError)
from vertexpulse.mesh.topology import Topology
from vertexpulse.model.model import VertexModel
from vertexpulse.physics.activity import PrescribedMotion, Protocol, Pulse
from vertexpulse.physics.energy import VertexEnergy
from vertexpulse.solve.driver import integrate
from vertexpulse.solve.options import SolverOptions
from vertexpulse.solve.result import Trajectory
from vertexpulse.space.plane import PeriodicBox, Plane
from vertexpulse.tissue.tissue import Tissue

__all__ = [
    "__version__", "provenance", "provenance_attrs", "PROVENANCE_PREFIX", "Tissue", "Topology",
    "Plane", "PeriodicBox", "VertexEnergy", "VertexModel",
    "Protocol", "Pulse", "PrescribedMotion", "SolverOptions", "integrate", "Trajectory",
    "TissueError", "SceneError", "SolverError", "VertexPulseError", "ParameterError",
    "ReplayError", "FitError",
]
