"""The physics written once over a space: the energy (one for the plane, the periodic box and
the sphere), its gradient and sparse Hessian, the cell shape (Q), activity (steps, pulses,
plasticity, expansion, prescribed motion)."""

from vertexpulse.physics.activity import (Pulse, Protocol, PrescribedMotion, pulse_shape,
                                          PULSE_QUANTITIES)
from vertexpulse.physics.energy import (VertexEnergy, EnergyState, cell_moduli, KERNELS,
                                        KERNELS_ENV, resolve_kernels)
from vertexpulse.physics.shape import (
    Ellipse,
    fit_ellipse,
    anisotropy,
    METHODS,
)
from vertexpulse.physics.sparse import CSCAssembler

__all__ = [
    "Pulse",
    "Protocol",
    "PrescribedMotion",
    "pulse_shape",
    "PULSE_QUANTITIES",
    "VertexEnergy",
    "EnergyState",
    "cell_moduli",
    "KERNELS",
    "KERNELS_ENV",
    "resolve_kernels",
    "Ellipse",
    "fit_ellipse",
    "anisotropy",
    "METHODS",
    "CSCAssembler",
]
