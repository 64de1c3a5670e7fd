"""vertexpulse: epithelial vertex models with active contraction pulses, on SUNDIALS.

Reproduces and extends Pérez-Verdugo, Reig, Cerda, Concha & Soto, "Modelling of active
contraction pulses in epithelial cells using the vertex model" (arXiv 2106.00824).
"""

from vertexpulse._meta import __version__
from vertexpulse.physics.activity import PrescribedMotion, Protocol, Pulse
from vertexpulse.solve.driver import integrate
from vertexpulse.physics.energy import VertexEnergy
from vertexpulse.errors import SceneError, SolverError, TissueError, VertexPulseError
from vertexpulse.model.model import VertexModel
from vertexpulse.solve.result import Trajectory
from vertexpulse.solve.options import SolverOptions
from vertexpulse.space.plane import PeriodicBox, Plane
from vertexpulse.tissue.tissue import Tissue
from vertexpulse.mesh.topology import Topology

__all__ = [
    "__version__", "Tissue", "Topology", "Plane", "PeriodicBox", "VertexEnergy", "VertexModel",
    "Protocol", "Pulse", "PrescribedMotion", "SolverOptions", "integrate", "Trajectory",
    "TissueError", "SceneError", "SolverError", "VertexPulseError",
]
