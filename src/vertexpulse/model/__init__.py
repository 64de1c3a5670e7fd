"""The model the solvers integrate: the state layout, the one vertex model (its right-hand side,
Jacobian and DAE form), the sphere constraint as its strategy, and the contract the solvers use."""

from vertexpulse.model.contract import Switches, SegmentedModel, ODEModel, DAEModel, T1Model
from vertexpulse.model.layout import StateLayout
from vertexpulse.model.constraint import SphereConstraint, constraint_for
from vertexpulse.model.model import VertexModel, JTimesCoefficients

__all__ = [
    "Switches",
    "SegmentedModel",
    "ODEModel",
    "DAEModel",
    "T1Model",
    "StateLayout",
    "SphereConstraint",
    "constraint_for",
    "VertexModel",
    "JTimesCoefficients",
]
