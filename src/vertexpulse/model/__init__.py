"""The model the solvers integrate: the state layout, the right-hand side and its Jacobian, the
sphere constraint, and the contract the solvers use."""

from vertexpulse.model.layout import StateLayout
from vertexpulse.model.model import VertexModel
from vertexpulse.model.sphere import SphereModel

__all__ = [
    "StateLayout",
    "VertexModel",
    "SphereModel",
]
