"""vertexpulse: epithelial vertex models with active contraction pulses, on SUNDIALS.

Reproduces and extends Pérez-Verdugo, Reig, Cerda, Concha & Soto, "Modelling of active
contraction pulses in epithelial cells using the vertex model" (arXiv 2106.00824).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("vertexpulse")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0+unknown"

from .activity import PrescribedMotion, Protocol, Pulse
from .driver import integrate
from .energy import VertexEnergy
from .errors import SceneError, SolverError, TissueError, VertexPulseError
from .model import VertexModel
from .result import Trajectory
from .solvers import SolverOptions
from .space import PeriodicBox, Plane
from .tissue import Tissue, Topology

__all__ = [
    "__version__", "Tissue", "Topology", "Plane", "PeriodicBox", "VertexEnergy", "VertexModel",
    "Protocol", "Pulse", "PrescribedMotion", "SolverOptions", "integrate", "Trajectory",
    "TissueError", "SceneError", "SolverError", "VertexPulseError",
]
