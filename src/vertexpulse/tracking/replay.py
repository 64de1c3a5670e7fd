"""Replaying a tracked tissue with the vertex model, on the sphere or the plane (paper Sec. V).

The border of the tracked patch follows the data; the rest moves by the vertex model (on the
sphere, or on the plane where the multiplier term is absent), with the pulses of a pulse table,
plasticity and expansion:

.. math::

    \\dot r_i = -\\nabla_i E + \\lambda_i r_i,\\ |r_i| = R \\ (\\text{free vertices}),\\qquad
    \\dot A_{0c} = -\\nu_A (A_{0c} - A_c) + f_{A,c}(t) + m_A A_{0c}(0),

and the same for ``P0`` (model note, "Killifish model"; paper Eqs. 2, 6, 7). Only what the
scene needs is modelled: the free vertices are those of the tracked tissue that are not prescribed
(``only_cell``: only that cell's vertices), and the model holds only the cells that have a free
vertex; every other cell and vertex follows the data (linear in time between frames, or with
``border = "cubic"`` the C2 cubic spline through them, :func:`build_replay`). The result
is a dataset over the whole tracked tissue, simulated next to measured, with the paper's goodness
of fit ``E1`` and ``E2`` as attributes.

T1 transitions (on by default, :class:`~vertexpulse.solve.T1Options`, passed by :func:`replay` to
the one driver) rearrange the modelled cells. Which edges swap on a tracked tissue: an edge of the
model whose two end vertices are both free and three-fold within the model (so inside it: every
cell around a free vertex has that free vertex and is modelled, so its valence in the model is its
valence in the tracked tissue), and whose two losing cells keep at least three sides
(:func:`~vertexpulse.tissue.t1.swappable_edges`). Border and other prescribed vertices never swap:
their motion is the data's, on the data's fixed topology; an edge with a prescribed end (or a
would-be triangle) that shrinks to ``l_T1`` stops the run with the refusal's message, naming the
edge in model and in tracked ids. The dataset names the T1s and the topology over time in the
tracked tissue's ids (:func:`replay`); cells that are not modelled keep their tracked cycles.

Scoring after a T1: the measured areas and perimeters are per cell (tracked cell ids never
change, a T1 keeps every cell), so ``E1`` and ``E2`` compare each cell's simulated area and
perimeter, measured on the cell's corner cycle of the topology in force at that frame, with the
cell's measurement, exactly as without T1s. The data's own cycles do not change (the tracks have
one topology), so after a T1 a simulated cell and its measurement may have different numbers of
sides; the score is still per cell.

Units: the data's (µm and hours for the killifish data); ``K_A`` in 1/(h µm²) is
``K_A l0² / l0²``.

How the pulses of a table become rates is a *pulse handling*, chosen by name: ``"paper"`` (the
pulse of Eqs. 6-7, :func:`~vertexpulse.physics.activity.pulse_shape`) is built in;
:mod:`vertexpulse.paper.pulse_emulation` registers ``"authors-code"`` (the authors' published
code, emulated) with :func:`register_pulse_handling` when :mod:`vertexpulse.paper` is imported.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass, replace

import numpy as np
import xarray as xr

from vertexpulse.errors import ReplayError, SceneWarning, SolverError, check_choice
from vertexpulse.io.formats import INDEX_DTYPE, index_attrs, mesh_dataset
from vertexpulse.mesh.topology import Topology
from vertexpulse.model.model import VertexModel
from vertexpulse.tracking.tissue import (
    PULSE_DTYPE,
    TrackedTissue,
    border_cells_from_edges,
    fan_areas_perimeters,
    goodness_of_fit,
    polygon_areas_perimeters,
    validate_tracks,
)
from vertexpulse.physics.activity import MOTION_INTERPOLATIONS, PrescribedMotion, Protocol, Pulse
from vertexpulse.physics.energy import VertexEnergy
from vertexpulse.solve.driver import integrate
from vertexpulse.solve.options import SolverOptions, T1Options
from vertexpulse.solve.result import t1_variables
from vertexpulse.tracking.format import add_area_flag, declare_units, time_attrs
from vertexpulse.space.plane import Plane
from vertexpulse.space.sphere import Sphere
from vertexpulse.tissue.builders import voronoi_patch
from vertexpulse.tissue.cap import spherical_cap_tissue
from vertexpulse.tissue.tissue import Tissue

__all__ = ["ReplayParameters", "Replay", "build_replay", "replay", "REPLAY_OPTIONS",
           "REPLAY_METHODS", "REPLAY_LINEAR_SOLVERS", "replay_options", "ACTIVITIES", "FREE_MODES", "pulses_from_table",
           "synthetic_tracks", "PLANE_REPLAY_OPTIONS", "default_t_final", "PulseHandling",
           "register_pulse_handling", "pulse_handling_named", "pulse_handlings", "BORDERS",
           "PULSE_KINKS"]

#: What the pulses of a table drive: the reference perimeter ``P0`` or area ``A0``.
ACTIVITIES = ("perimeter", "medial")
#: Which vertices a replay moves (:func:`build_replay`'s ``free``).
FREE_MODES = ("inner", "passive")
#: How the prescribed border moves between frames (:func:`build_replay`'s ``border``; the
#: interpolations of :class:`~vertexpulse.physics.activity.PrescribedMotion`); the first is the
#: default.
BORDERS = MOTION_INTERPOLATIONS
#: What the solver does at the pulses' start, kink and end (:func:`build_replay`'s
#: ``pulse_kinks``): restart there (default) or integrate through.
PULSE_KINKS = ("restart", "through")


@dataclass(frozen=True)
class ReplayParameters:
    """Global parameters of the tracked-tissue model (all rates in 1/h).

    Attributes
    ----------
    K_A_l0sq : float
        ``K_A l0²`` [1/h]; ``K_A = K_A_l0sq / l0**2``.
    l0 : float
        Length unit [µm] of ``K_A_l0sq``.
    K_P, nu_A, nu_P, m_A, m_P : float
    J : float
        Line tension [µm/h].
    activity : {"perimeter", "medial"}
        Which reference the pulses of the table drive (``P0`` or ``A0``).

    The defaults are the paper's final set (the killifish data README;
    :data:`vertexpulse.paper.PAPER_PARAMETERS`).
    """

    K_A_l0sq: float = 6.25
    l0: float = 50.0
    K_P: float = 4.82
    nu_A: float = 3.20
    nu_P: float = 0.0
    m_A: float = 0.05
    m_P: float = 0.0
    J: float = 0.0
    activity: str = "perimeter"

    def __post_init__(self):
        check_choice("activity", self.activity, ACTIVITIES, ReplayError)
        for name in ("K_A_l0sq", "l0", "K_P", "nu_A", "nu_P", "m_A", "m_P", "J"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0 or (name == "l0" and v == 0):
                raise ReplayError(f"parameter {name} must be finite and >= 0, got {v}")

    @property
    def K_A(self) -> float:
        return self.K_A_l0sq / self.l0 ** 2


@dataclass(frozen=True)
class PulseHandling:
    """How the pulses of a table become rates in a replay.

    Attributes
    ----------
    name : str
        What ``pulse_handling`` arguments and the ``--pulse-handling`` flag call it.
    build : callable or None
        ``build(tissue, energy, protocol, motion, *, pulses, t_final, t_origin, frame_dt,
        options, **model_kw) -> model``: the model of the replay, with ``pulses`` (in model cell
        ids) and ``options`` (the handling's own keyword arguments of :func:`build_replay`);
        None: a plain :class:`~vertexpulse.model.VertexModel` (the protocol's pulses).
    euler_order : str
        The Euler order of updates that goes with it (:func:`replay_options`).
    exact_sensitivities : bool
        Whether the forward sensitivities of a fit (:mod:`vertexpulse.tracking.sensitivity`)
        apply: they differentiate the protocol's own pulses.
    """

    name: str
    build: object = None
    euler_order: str = "simultaneous"
    exact_sensitivities: bool = True


_HANDLINGS: dict = {"paper": PulseHandling("paper")}


def register_pulse_handling(handling: PulseHandling) -> PulseHandling:
    """Make ``handling`` available by its name (a second registration of a name replaces it)."""
    _HANDLINGS[handling.name] = handling
    return handling


def pulse_handlings() -> tuple:
    """The names of the pulse handlings known now."""
    return tuple(_HANDLINGS)


def pulse_handling_named(name: str) -> PulseHandling:
    """The pulse handling called ``name``.

    Raises
    ------
    ReplayError
        An unknown name (``"authors-code"`` comes with :mod:`vertexpulse.paper`).
    """
    check_choice("pulse_handling", name, pulse_handlings(), ReplayError)
    return _HANDLINGS[name]


#: Solver of a replay: IDA on the DAE with the exact iteration matrix, dense (LAPACK, a few
#: hundred unknowns), Baumgarte stabilisation gamma = 100 /h, rtol = atol = 1e-6 (positions in
#: µm: 6e-4 µm on |r| = 594 µm; drift off the sphere ~1e-9 R on the killifish replay, 1e-8 R at
#: rtol 1e-5). The killifish replay to 11 h with the compiled kernels (issue 13, 2026-12-23):
#: 2.6-2.8 s alone and 3.1 s each with two at once on two cores, against 3.4-3.7 s with
#: SUNDIALS' own dense LU; SuperLU_MT (``linear_solver = "sparse"``) is about as fast (2.4 s,
#: 2.5-2.9 s) once its BLAS runs one thread (``solve.solvers.sundials_blas_single_threaded``;
#: with two threads, two replays at once took 6.6 s each). With IDA's residual and iteration
#: matrix compiled (issue 22; ``VertexModel.residual_evaluator``), the cubic-border replay with
#: the pulses integrated through: dense 0.52-0.61 s, sparse 0.43-0.51 s (best of 3, 3 rounds
#: alternating, load 3-6 on 2 cores); sparse moves its E1 by -5e-6 relative (round-off in the
#: linear solves changes the steps: 2 187 instead of 2 218), dense keeps it to the bit.
REPLAY_OPTIONS = SolverOptions(method="ida", linear_solver="dense", rtol=1e-6, atol=1e-6,
                               constraint="stabilise", stabilisation=100.0)
#: The methods a replay offers: IDA on the DAE, CVODE and Euler on the constrained ODE (on the
#: plane: CVODE and Euler on the ODE).
REPLAY_METHODS = ("ida", "cvode-bdf", "cvode-adams", "euler")
#: Solver of a replay on the plane: CVODE BDF with the exact Jacobian, dense (a few hundred
#: unknowns), rtol = atol = 1e-6 (positions in the data's length unit).
PLANE_REPLAY_OPTIONS = SolverOptions(method="cvode-bdf", linear_solver="dense", rtol=1e-6,
                                     atol=1e-6)


#: IDA's linear solvers a replay offers: LAPACK's dense LU (the default) or SuperLU_MT with the
#: compiled sparse Jacobian (10-20 % faster on the killifish replay; its round-off takes
#: another path: 2 187 steps instead of 2 218 with the cubic border, E1 -5e-6 relative).
REPLAY_LINEAR_SOLVERS = ("dense", "sparse")


def replay_options(method: str | None = None, rtol: float | None = None,
                   dt: float | None = None, *, pulse_handling: str = "paper",
                   space: str = "sphere", linear_solver: str | None = None) -> SolverOptions:
    """Solver options of a replay with ``method`` (one of :data:`REPLAY_METHODS`; default IDA on
    the sphere, CVODE BDF on the plane).

    On the sphere, IDA is :data:`REPLAY_OPTIONS`; CVODE on the constrained ODE needs GMRES with
    difference-quotient products and projection. On the plane (no constraint), CVODE is
    :data:`PLANE_REPLAY_OPTIONS` (``"cvode-adams"``: the same with Adams) and IDA is refused.
    Euler steps ``dt`` (default: that of :data:`REPLAY_OPTIONS`). ``rtol`` (default 1e-6) is also
    the absolute tolerance (positions in µm, or the data's length unit).

    With Euler, the pulse handling's own order of updates (:class:`PulseHandling`
    ``euler_order``): ``"authors-code"`` (:mod:`vertexpulse.paper.pulse_emulation`) copies the
    authors' order within a step, ``euler_order = "references-first"``: ``A0`` and ``P0`` are
    advanced first and the vertices move with the new references (their ``Tissue.evol_vertex``:
    ``A0_P0_nuevas_vertex()`` before ``pos_nuevas_vertex()``;
    :class:`~vertexpulse.solve.solvers.EulerSolver`). The other methods and the paper's pulse
    handling keep plain Euler's order (both from the old state).

    ``linear_solver`` (IDA only, one of :data:`REPLAY_LINEAR_SOLVERS`) replaces IDA's dense LU.

    Raises
    ------
    ReplayError
        An unknown ``method``, ``pulse_handling`` or ``linear_solver``, or a linear solver
        with another method than IDA.
    ParameterError
        A bad tolerance or step.
    """
    check_choice("space", space, ("sphere", "plane"), ReplayError)
    if linear_solver is not None:
        check_choice("linear_solver", linear_solver, REPLAY_LINEAR_SOLVERS, ReplayError)
    if method is None:
        method = "ida" if space == "sphere" else "cvode-bdf"
    check_choice("method", method, REPLAY_METHODS, ReplayError)
    order = pulse_handling_named(pulse_handling).euler_order
    rtol = REPLAY_OPTIONS.rtol if rtol is None else rtol
    if space == "plane" and method == "ida":
        raise ReplayError("method ida integrates the sphere's DAE; a planar replay is an "
                          "ODE: use cvode-bdf (default), cvode-adams or euler")
    if linear_solver is not None and method != "ida":
        raise ReplayError(f"linear_solver = {linear_solver!r} is IDA's; method {method!r} "
                          "has its own" + (" (the plane's replay is an ODE: no IDA)"
                                           if space == "plane" else ""))
    kw = dict(method=method, rtol=rtol, atol=rtol)
    if dt is not None:
        kw["dt"] = dt
    if method == "euler":
        kw["euler_order"] = order
    if space == "plane":
        return replace(PLANE_REPLAY_OPTIONS, **kw)
    if method.startswith("cvode"):
        kw.update(linear_solver="gmres", preconditioner="none", jtimes="dq",
                  constraint="project")
    if linear_solver is not None:
        kw["linear_solver"] = linear_solver
    return replace(REPLAY_OPTIONS, **kw)


@dataclass(eq=False)
class Replay:
    """A tracked tissue made into a model, with the maps back to the tracked tissue.

    Attributes
    ----------
    tracked : TrackedTissue
    model : VertexModel
        On the modelled cells only.
    cells : ndarray of int, shape (Cm,)
        Tracked ids of the modelled cells (model cell ``k`` is tracked cell ``cells[k]``).
    vertices : ndarray of int, shape (Vm,)
        Tracked ids of the model's vertices.
    free : ndarray of int
        Tracked ids of the free vertices.
    pulses : tuple of Pulse
        In tracked cell ids.
    parameters : ReplayParameters
    t_final : float
    only_cell : int or None
    free_mode : {"inner", "passive"}
    pulse_handling : {"paper", "authors-code"}
        How the pulses become rates (:func:`build_replay`).
    border : {"linear", "cubic"}
        The prescribed border's interpolation between frames (:func:`build_replay`).
    pulse_kinks : {"restart", "through"}
        Whether the solver restarts at the pulses' breakpoints (:func:`build_replay`).
    """

    tracked: TrackedTissue
    model: object
    cells: np.ndarray
    vertices: np.ndarray
    free: np.ndarray
    pulses: tuple
    parameters: ReplayParameters
    t_final: float
    only_cell: int | None = None
    free_mode: str = "inner"
    pulse_handling: str = "paper"
    border: str = "linear"
    pulse_kinks: str = "restart"

    @property
    def frame_times(self) -> np.ndarray:
        """The tracked frame times in ``[t0, t_final]`` (the output times)."""
        ts = self.tracked.times
        return ts[ts <= self.t_final + 1e-9 * max(1.0, self.t_final)]


def default_t_final(tracked: TrackedTissue) -> float:
    """The end of a replay when none is asked for: the last frame at which every inner cell has
    a measured area and perimeter (11 h on the killifish data, whose tracks run on to 28.8 h
    unmeasured), or the last frame."""
    t = tracked.times
    if tracked.areas is None or tracked.perimeters is None:
        return float(t[-1])
    inner = tracked.inner_cells
    ok = (np.isfinite(tracked.areas[:, inner]).all(axis=1)
          & np.isfinite(tracked.perimeters[:, inner]).all(axis=1))
    ok[0] = True
    return float(t[np.flatnonzero(ok)[-1]]) if ok[1:].any() else float(t[-1])


def pulses_from_table(tracked: TrackedTissue, activity: str, pulse_table=None) -> tuple:
    """The pulses (tracked cell ids) of the rows switched on of ``pulse_table`` (default
    ``tracked.pulses["perimeter"]``), driving ``P0`` (``activity = "perimeter"``) or ``A0``."""
    check_choice("activity", activity, ACTIVITIES, ReplayError)
    table = pulse_table
    if table is None:
        table = tracked.pulses.get("perimeter")
    if table is None:
        return ()
    q = "P" if activity == "perimeter" else "A"
    return tuple(Pulse(int(row["cell"]), q, float(row["t0"]), float(row["duration"]),
                       float(row["amplitude"]), float(row["fraction"]))
                 for row in table if row["on"])



def _unscorable(tracked: TrackedTissue, t_final: float) -> str | None:
    """Why a replay to ``t_final`` could score no frame (the frames :func:`replay` scores:
    those after the first whose inner cells all carry a measured area and perimeter; two at
    least), or None when it can, or when the data carry no measurements at all."""
    if tracked.areas is None or tracked.perimeters is None:
        return None
    n = int(np.searchsorted(tracked.times, t_final + 1e-9, side="right"))
    if n < 3:
        return (f"t_final = {t_final:g} {tracked.time_units} reaches {n} frame(s) and E1/E2 "
                "score the frames before the last one reached, at least two of them: give a "
                f"t_final at or after the third frame ({tracked.times[2]:g} "
                f"{tracked.time_units})" if tracked.n_frames >= 3 else
                f"the tracks hold {tracked.n_frames} frames and E1/E2 score the frames before "
                "the last one, at least two of them: a movie of three frames or more is scored")
    inner = tracked.inner_cells
    rows = slice(0, max(n - 1, 0))
    ok = {name: np.isfinite(values[rows][:, inner]) for name, values in
          (("measured_area", tracked.areas), ("measured_perimeter", tracked.perimeters))}
    if int((ok["measured_area"].all(axis=1) & ok["measured_perimeter"].all(axis=1)).sum()) >= 2:
        return None
    for name, fin in ok.items():
        never = np.flatnonzero(~fin.any(axis=0)) if fin.size else np.array([], dtype=int)
        if never.size:
            return (f"{name} is missing (NaN) in every frame to t_final for inner cell "
                    f"{int(inner[never[0]])}" + (f" and {never.size - 1} more" if never.size > 1
                                                 else ""))
    return ("fewer than two frames to t_final have a measured area and perimeter for every "
            "inner cell")


def build_replay(tracked: TrackedTissue, parameters: ReplayParameters = ReplayParameters(), *,
                 t_final: float = 11.0, only_cell: int | None = None, free: str = "inner",
                 pulse_table=None, pulses=None, pulse_handling: str = "paper",
                 border: str = "linear", pulse_kinks: str = "restart",
                 **handling_options) -> Replay:
    """Make the model of a tracked tissue (module docstring).

    Parameters
    ----------
    tracked : TrackedTissue
    parameters : ReplayParameters
    t_final : float
        End of the replay [h] (at most the last frame).
    only_cell : int, optional
        Free only this (tracked) cell's non-prescribed vertices (the paper's cell-by-cell fits).
    free : {"inner", "passive"}
        Without ``only_cell``: free every vertex the data do not prescribe ("inner"), or only
        those that belong to no pulsing cell ("passive", the paper's first-stage global fit, in
        which the pulsing cells' vertices follow the data too).
    pulse_table : structured ndarray (:data:`vertexpulse.tracking.tissue.PULSE_DTYPE`), optional
        Default ``tracked.pulses["perimeter"]`` (the pulse table's rows switched on); the pulses
        drive ``P0`` or ``A0`` as ``parameters.activity`` says.
    pulses : sequence of Pulse, optional
        Explicit pulses (tracked cell ids) instead of a table.
    pulse_handling : {"paper", "authors-code"}
        "paper" (default): the paper's pulse, ``f(t) = C1 X0(0) s(t)`` inside ``[t0, t0 + dT]``
        and zero outside (Eqs. 6-7, :func:`~vertexpulse.physics.activity.pulse_shape`).
        "authors-code": the pulse as the authors' published code applies it (repository
        FernandaPerezV/Annual-Killifish-Interface, ``classes_and_functions.py``, function
        ``c_t_nuevo_gral`` and method ``Cell.P_vertex``): sampled on their step grid
        ``k authors_dt`` from the first frame, ``f = H_k X0(0)`` on step ``k``, the samples from
        a float ``np.arange`` (an extra sample when ``d_i / dt`` rounds up), and the last sample
        of the window held for the rest of the run, ``H_inf ~ C1 pi dt d1 / d2**2`` (C1 pi dt /
        d2 at fraction 1/2); :mod:`vertexpulse.paper.pulse_emulation` gives the formulas. With
        Euler at ``dt = authors_dt`` the rates are exactly theirs; with
        :data:`AUTHORS_CODE_PARAMETERS` and their order of updates
        (``replay_options("euler", dt=authors_dt, pulse_handling="authors-code")``) the replay
        reproduces the E1/E2 their code prints to 0.1 % (killifish study README). Any other
        name registered with :func:`register_pulse_handling`.
    border : {"linear", "cubic"}
        How the prescribed vertices move between frames (:data:`BORDERS`,
        :class:`~vertexpulse.physics.activity.PrescribedMotion`): "linear" (default, as the
        paper's authors do: every frame is a breakpoint, where the solver restarts) or "cubic"
        (the C2 cubic spline through the frames: no restart at the frames; on the killifish
        replay to 11 h, 3730 -> 2684 IDA steps, E1 and E2 up by 0.1 %,
        ``benchmarks/bench_replay.py``). The data at the frames are the same either way.
    pulse_kinks : {"restart", "through"}
        "restart" (default): the solver restarts at every pulse's start, kink and end; "through":
        it integrates through them (:class:`~vertexpulse.physics.activity.Protocol`
        ``pulse_breakpoints``; the pulse rates are continuous there).
    **handling_options
        The pulse handling's own options ("authors-code": ``authors_dt``, the authors' step [h]
        it samples on, 0.01 as in their ``MainFile.py``).

    Raises
    ------
    ReplayError
        ``t_final`` outside the tracked frames, an unknown ``free``, ``only_cell`` unknown or
        without free vertices, a pulse on an unknown cell, an unknown ``pulse_handling`` (or two
        pulses of one quantity on one cell with "authors-code").
    """
    t0, t_last = float(tracked.times[0]), float(tracked.times[-1])
    tu = tracked.time_units
    check_choice("border", border, BORDERS, ReplayError)
    check_choice("pulse_kinks", pulse_kinks, PULSE_KINKS, ReplayError)
    if tracked.n_frames < 2:
        raise ReplayError(f"the tracks hold one frame (t = {t0:g} {tu}): nothing to replay "
                          "(a replay follows the data from the first frame to a later one)")
    if not t0 < t_final <= t_last + 1e-9:
        raise ReplayError(f"t_final = {t_final} {tu} outside the tracked frames "
                          f"({t0}..{t_last} {tu})")
    unscored = _unscorable(tracked, t_final)
    if unscored:
        warnings.warn(f"{unscored}: E1 and E2 will be NaN", SceneWarning, stacklevel=2)
    n_v = tracked.n_vertices
    p = parameters
    if pulses is None:
        pulses = pulses_from_table(tracked, p.activity, pulse_table)
    check_choice("free", free, FREE_MODES, ReplayError)
    handling = pulse_handling_named(pulse_handling)
    if handling.build is None and handling_options:
        raise ReplayError(f"pulse_handling {pulse_handling!r} takes no options, got "
                          f"{sorted(handling_options)}")
    free_mode = free
    free_mask = np.ones(n_v, dtype=bool)
    free_mask[tracked.prescribed] = False
    if free == "passive" and only_cell is not None:
        raise ReplayError(f"only_cell = {only_cell} frees only that cell's vertices and free = "
                          "'passive' chooses among all of them: give one of the two")
    if free == "passive":
        for pl in pulses:
            if 0 <= pl.cell < tracked.n_cells:
                free_mask[tracked.cells[pl.cell]] = False
    if only_cell is not None:
        c = int(only_cell)
        if not 0 <= c < tracked.n_cells:
            raise ReplayError(f"only_cell = {c}: no such cell (cells are "
                              f"0..{tracked.n_cells - 1})")
        only = np.zeros(n_v, dtype=bool)
        only[tracked.cells[c]] = True
        free_mask &= only
        if not free_mask.any():
            raise ReplayError(f"only_cell = {c}: every vertex of cell {c} is prescribed (a "
                             "border cell); choose an inner cell")
    free = np.flatnonzero(free_mask)
    if not free.size:
        raise ReplayError("the tracked tissue has no free vertex: nothing to simulate")
    cells = np.array([c for c, cyc in enumerate(tracked.cells) if free_mask[cyc].any()])
    vertices = np.unique(np.concatenate([tracked.cells[c] for c in cells]))
    local = -np.ones(n_v, dtype=np.int64)
    local[vertices] = np.arange(len(vertices))
    topo = Topology.from_cells(len(vertices), [local[tracked.cells[c]] for c in cells])
    r0 = tracked.positions[0, vertices].copy()
    fm = free_mask[vertices]
    prescribed_local = np.flatnonzero(~fm)
    if tracked.space == "sphere":
        radius = float(tracked.radius)
        r0[fm] *= (radius / np.linalg.norm(r0[fm], axis=1))[:, None]
        space = Sphere(radius)
    else:
        space = Plane()
    tissue = Tissue(topo, r0, space, prescribed_local)
    frames = tracked.times <= t_final + 1e-9
    at_frame = np.isclose(tracked.times, t_final, rtol=0, atol=1e-9).any()
    if frames.sum() < len(tracked.times) and not at_frame:
        frames[np.argmax(~frames)] = True       # one frame past t_final, for interpolation
    prescribed_positions = tracked.positions[frames][:, vertices[prescribed_local]]
    gone = ~np.isfinite(prescribed_positions).all(axis=2)
    if gone.any():
        # a T1 of the data among prescribed vertices: the model keeps the first frame's vertices
        f, k = (int(i) for i in np.argwhere(gone)[0])
        v = int(vertices[prescribed_local[k]])
        raise ReplayError(
            f"prescribed vertex {v} does not exist at frame {f} (t = {tracked.times[f]:g} "
            f"{tu}): the data rearrange the tissue's border or a prescribed junction there; "
            f"the model follows prescribed vertices of the first frame's topology only, so "
            f"replay up to t_final = {tracked.times[f - 1]:g} {tu} at most")
    motion = PrescribedMotion(tracked.times[frames], prescribed_positions, interpolation=border)
    cell_local = -np.ones(tracked.n_cells, dtype=np.int64)
    cell_local[cells] = np.arange(len(cells))
    model_pulses = []
    for pl in pulses:
        if not 0 <= pl.cell < tracked.n_cells:
            raise ReplayError(f"pulse on cell {pl.cell}: no such cell")
        if cell_local[pl.cell] >= 0:
            model_pulses.append(Pulse(int(cell_local[pl.cell]), pl.quantity, pl.t0, pl.duration,
                                      pl.amplitude, pl.fraction))
    protocol = Protocol(t_final=float(t_final), t_relax=t0, nu_A=p.nu_A, nu_P=p.nu_P, m_A=p.m_A,
                        m_P=p.m_P, pulses=tuple(model_pulses),
                        pulse_breakpoints=pulse_kinks == "restart")
    energy = VertexEnergy(tissue, K_A=p.K_A, K_P=p.K_P, J=p.J)
    # A0 and P0 start at the frame-1 geometry, in the model's own measure (projected fan on the
    # sphere, the polygon on the plane)
    g0 = space.geometry(tracked.positions[0][vertices][topo.corner_vertex], topo)
    kw = dict(A0_init=g0.area, P0_init=g0.perimeter, cell_ids=cells, vertex_ids=vertices)
    if handling.build is not None:
        # the frame interval enters the authors' samples' offset through round-off only
        frame_dt = round(float(np.median(np.diff(tracked.times))), 12)
        model = handling.build(tissue, energy, protocol, motion, pulses=model_pulses,
                               t_final=float(t_final), t_origin=t0, frame_dt=frame_dt,
                               options=handling_options, **kw)
    else:
        model = VertexModel(tissue, energy, protocol, motion, **kw)
    return Replay(tracked, model, cells, vertices, free, tuple(pulses), p, float(t_final),
                  None if only_cell is None else int(only_cell), free_mode, pulse_handling,
                  border, pulse_kinks)


def _tracked_cycles(rep: Replay, model=None) -> list[np.ndarray]:
    """The tracked tissue's cells as vertex cycles in tracked ids, the modelled ones on the
    topology of ``model`` (a model of the run, e.g. one of ``Trajectory.topologies``; default
    ``rep.model``, whose cycles are the data's).

    Returns
    -------
    list of ndarray of int64
        ``C`` counter-clockwise cycles (cells that are not modelled: the data's own).
    """
    cycles = [np.asarray(c, dtype=np.int64) for c in rep.tracked.cells]
    if model is None or model is rep.model:
        return cycles
    topo = model.topology
    for k, c in enumerate(rep.cells):
        cycles[int(c)] = rep.vertices[topo.corner_vertex[topo.cell_offsets[k]:
                                                         topo.cell_offsets[k + 1]]]
    return cycles


def _add_t1(ds: xr.Dataset, rep: Replay, traj, nt: int, t1: T1Options) -> None:
    """The T1s (dimension ``t1``) and the tracked tissue's topologies over time (dimension
    ``topology``) of :func:`replay`, in tracked ids."""
    ev = [e.named(rep.vertices, rep.cells) for e in traj.t1_events]
    n = len(ev)
    var = t1_variables(ev, time_units=rep.tracked.time_units, ids="tracked ")
    cycles = [_tracked_cycles(rep, m) for _, m in traj.topologies]
    kmax = max(len(c) for cyc in cycles for c in cyc)
    verts = -np.ones((len(cycles), rep.tracked.n_cells, kmax), dtype=INDEX_DTYPE)
    for i, cyc in enumerate(cycles):
        for c, cv in enumerate(cyc):
            verts[i, c, :len(cv)] = cv
    var["topology_time"] = ("topology", np.array([t for t, _ in traj.topologies], dtype=float),
                            {"units": rep.tracked.time_units,
                             "long_name": "time from which the topology holds"})
    var["topology_cell_vertices"] = (("topology", "cell", "corner"), verts, index_attrs(
        "counter-clockwise tracked vertices of each cell, padded with -1", mesh="mesh",
        location="face"))
    var["time_topology"] = ("time", np.asarray(traj.time_topology[:nt], dtype=INDEX_DTYPE),
                            index_attrs("index of the topology in force at the frame (the one "
                                        "before the T1 at a frame that coincides with one)"))
    ds.update(var)
    scale = rep.model.mean_edge_length()
    # the counts are those of the rows written (the flagged rows for the flip-flops)
    ds.attrs.update({"n_t1": n, "n_flip_flops": int(ds["t1_flip_flop"].values.sum()),
                     "warnings": "\n".join(traj.warnings),
                     "t1_enabled": int(t1.enabled), "t1_threshold": t1.threshold,
                     "t1_new_length": t1.new_length, "l_T1_um": t1.threshold * scale,
                     "l_new_um": t1.new_length * scale})


def replay(rep: Replay, options: SolverOptions = REPLAY_OPTIONS, *, progress: bool = False,
           frames=None, t1: T1Options | None = None,
           on_step=None) -> tuple[object, xr.Dataset]:
    """Run a :class:`Replay` and compare it with the data.

    Parameters
    ----------
    rep : Replay
    options : SolverOptions
    progress : bool
    frames : iterable of int, optional
        1-based frames of ``E1``/``E2`` (default 1 .. the frame before ``t_final``; the paper's
        1..55 for the 11 h replay).
    t1 : T1Options, optional
        T1 transitions of the model's cells (default ``T1Options()``: on; module docstring for
        which edges swap and how a T1 is scored).
    on_step : callable, optional
        Called with a :class:`~vertexpulse.solve.StepInfo` after every accepted internal step
        (:func:`~vertexpulse.solve.integrate`'s observer; e.g. the step sizes of a benchmark).

    Returns
    -------
    trajectory : Trajectory
    dataset : xarray.Dataset
        Over the whole tracked tissue at the frame times (time in h): ``position``
        (time, vertex, spatial) simulated for the free vertices and the data elsewhere;
        ``area``, ``perimeter`` (time, cell) of the simulated tissue (projected fan, chords);
        ``measured_area``, ``measured_perimeter``; ``A0``, ``P0`` (NaN for cells not modelled);
        flags ``modelled``, ``border``, ``pulsing`` (cell) and ``free`` (vertex); pulse table
        ``pulse_*`` (pulse); attributes ``pulse_handling``, ``border_interpolation`` ("linear" or
        "cubic") and ``pulse_kinks`` ("restart" or "through") (:func:`build_replay`), ``E1``,
        ``E2``
        ``E_frames_skipped`` (frames left out because some inner cell has no measurement
        there), and ``E_frames`` (the frames scored:
        those reached when the run stopped early, ``status`` then says "failed"), the
        parameters, the solver and its counters. The T1s in tracked ids: ``t1_time`` (t1) [h],
        ``t1_vertices`` (t1, t1_vertex), ``t1_cells`` (t1, t1_cell_role: the two cells that
        lose the junction, then the two that gain it), ``t1_reversal``, ``t1_flip_flop`` (t1),
        attributes ``n_t1``, ``n_flip_flops``, ``t1_*`` and ``l_T1_um``/``l_new_um``; the
        tracked tissue's topology over time: ``topology_time`` (topology) [h],
        ``topology_cell_vertices`` (topology, cell, corner; padded with -1) and
        ``time_topology`` (time), the index of the topology at each frame. The UGRID mesh
        (``cell_vertices``) is the t = 0 topology; ``area``/``perimeter`` are measured on each
        frame's own.

        Units are the tracked tissue's own (``length_units``/``time_units``: µm and h for
        the killifish data, ``"um"``/``"h"``; ``"px"``/``"frame"`` for an uncalibrated movie,
        defined in ``units_definitions``); every id and index variable is int32 with
        ``_FillValue = -1``; flags carry ``flag_values``/``flag_meanings`` and no ``units``;
        ``measured_area_flag`` (time, cell) flags the measured areas that are not positive
        (border cells of the killifish data), which are kept as given.
    """
    tracked = rep.tracked
    times = rep.frame_times
    t1 = T1Options() if t1 is None else t1
    traj = integrate(rep.model, options, times, t_start=float(times[0]), progress=progress,
                     t1=t1, on_step=on_step)
    # the frames reached (a failed run may end with its last healthy state between frames)
    nt = int(np.sum(np.isin(traj.times, times)))
    pos = np.array(tracked.positions[:nt], dtype=float)
    pos[:, rep.vertices] = traj.positions[:nt]
    topo_full = Topology.from_cells(tracked.n_vertices, tracked.cells)
    # the data's definition (the same as the model's), on each frame's topology; tracked border
    # cells may have zero-length edges at some frames, which the model's geometry (unit edge
    # vectors) rejects
    areas = np.empty((nt, tracked.n_cells))
    perims = np.empty((nt, tracked.n_cells))
    # modelled cells on the model's topology in force, the others on the data's own cycles of
    # that frame (which may change between frames: T1s in the data)
    in_force = np.asarray(traj.time_topology[:nt], dtype=np.int64)
    sphere = tracked.space == "sphere"
    modelled = np.zeros(tracked.n_cells, dtype=bool)
    modelled[rep.cells] = True
    groups: dict = {}
    for f in range(nt):
        key = (int(in_force[f]), 0 if tracked.frame_cells is None else f)
        groups.setdefault(key, []).append(f)
    for (i, f0), at in groups.items():
        cyc = _tracked_cycles(rep, traj.topologies[i][1])
        if tracked.frame_cells is not None:
            data = tracked.cells_at(f0)
            cyc = [cyc[c] if modelled[c] else np.asarray(data[c], dtype=np.int64)
                   for c in range(tracked.n_cells)]
        areas[at], perims[at] = (fan_areas_perimeters(pos[at], cyc, definition="projected")
                                 if sphere else polygon_areas_perimeters(pos[at], cyc))
    A0 = np.full((nt, tracked.n_cells), np.nan)
    P0 = np.full((nt, tracked.n_cells), np.nan)
    a0, p0 = traj.references
    A0[:, rep.cells], P0[:, rep.cells] = a0[:nt], p0[:nt]
    skipped = 0
    if frames is None:
        frames = range(1, len(times))
        if tracked.areas is not None and tracked.perimeters is not None:
            # the frames whose scored cells all carry a measurement (NaN: none that frame)
            rows = np.isfinite(tracked.areas[:, tracked.inner_cells]).all(axis=1) & \
                np.isfinite(tracked.perimeters[:, tracked.inner_cells]).all(axis=1)
            skipped = sum(1 for f in frames if not rows[f - 1])
            frames = [f for f in frames if rows[f - 1]]
    # a run that stopped early is scored on the frames it reached (E_frames says which)
    frames = [f for f in frames if f <= nt]
    if len(frames) < 2:          # stopped before the second frame: nothing worth a score
        frames = []
    e1 = e2 = float("nan")
    if tracked.areas is not None and tracked.perimeters is not None and frames:
        e1, e2 = goodness_of_fit(areas, perims, tracked, frames)
    # the UGRID mesh of the first frame (a vertex that appears later sits at its first position)
    first = np.argmax(tracked.present(), axis=0)
    at0 = tracked.positions[first, np.arange(tracked.n_vertices)]
    full = Tissue(topo_full, at0, Sphere(float(tracked.radius)) if sphere else Plane(),
                  tracked.prescribed)
    lu, tu = tracked.length_units, tracked.time_units
    ds = mesh_dataset(full, length_units=lu)
    cell = {"mesh": "mesh", "location": "face"}
    ds = ds.assign_coords(time=("time", times[:nt], time_attrs(tu, "time")))
    # collected, then added in two merges (one before the area flag, which reads them)
    var = {}
    var["position"] = (("time", "vertex", "spatial"), pos,
                       {"units": lu, "long_name": "vertex position (simulated where free)"})
    how = "fan projected on the centroid normal" if sphere else "polygon"
    var["area"] = (("time", "cell"), areas, {"units": f"{lu}^2", "long_name": "simulated cell "
                                             f"area ({how})", **cell})
    var["perimeter"] = (("time", "cell"), perims, {"units": lu, "long_name": "simulated cell "
                                                   "perimeter (straight edges)", **cell})
    for name, arr, unit in (("measured_area", tracked.areas, f"{lu}^2"),
                            ("measured_perimeter", tracked.perimeters, lu)):
        if arr is not None:
            var[name] = (("time", "cell"), np.asarray(arr[:nt], float),
                         {"units": unit, "long_name": name.replace("_", " "), **cell})
    ds = ds.assign(var)
    if tracked.areas is not None:
        add_area_flag(ds)
    var = {}
    var["A0"] = (("time", "cell"), A0, {"units": f"{lu}^2", "long_name": "reference area",
                                        **cell})
    var["P0"] = (("time", "cell"), P0, {"units": lu, "long_name": "reference perimeter",
                                        **cell})
    flags = {"flag_values": np.array([0, 1], dtype=np.int8)}

    def flag(n, idx):
        f = np.zeros(n, dtype=np.int8)
        f[np.asarray(idx, dtype=np.int64)] = 1
        return f

    pulse_cells = sorted({pl.cell for pl in rep.pulses})
    var["modelled"] = ("cell", flag(tracked.n_cells, rep.cells),
                       {**flags, **cell, "flag_meanings": "data modelled",
                        "long_name": "cell held by the model"})
    var["border"] = ("cell", flag(tracked.n_cells, tracked.border_cells),
                     {**flags, **cell, "flag_meanings": "inner border",
                      "long_name": "border cell (vertices follow the data)"})
    var["pulsing"] = ("cell", flag(tracked.n_cells, pulse_cells),
                      {**flags, **cell, "flag_meanings": "no_pulse pulsing",
                       "long_name": "cell with a contraction pulse"})
    var["free"] = ("vertex", flag(tracked.n_vertices, rep.free),
                   {**flags, "mesh": "mesh", "location": "node", "flag_meanings": "data free",
                    "long_name": "vertex moved by the model"})
    if rep.pulses:
        var["pulse_cell"] = ("pulse", np.array([pl.cell for pl in rep.pulses],
                                               dtype=INDEX_DTYPE),
                             index_attrs("cell of the pulse"))
        var["pulse_t0"] = ("pulse", [pl.t0 for pl in rep.pulses], {"units": tu,
                                                                   "long_name": "pulse start"})
        var["pulse_duration"] = ("pulse", [pl.duration for pl in rep.pulses],
                                 {"units": tu, "long_name": "pulse duration dT"})
        var["pulse_amplitude"] = ("pulse", [pl.amplitude for pl in rep.pulses],
                                  {"units": f"1/{tu}", "long_name": "pulse amplitude C1"})
        var["pulse_fraction"] = ("pulse", [pl.fraction for pl in rep.pulses],
                                 {"units": "1", "long_name": "contracting fraction of dT"})
    ds = ds.assign(var)
    declare_units(ds, lu, tu)
    run_attrs = traj.run_attributes()
    keep = ("vertexpulse_version", "sksundae_version", "sundials_version", "solver", "rtol",
            "atol", "dt", "status", "message", "wall_time_s", "state_layout", "drift_control",
            "max_constraint_drift", "stabilisation")
    ds.attrs.update({k: run_attrs[k] for k in keep if k in run_attrs})
    ds.attrs.update({k: v for k, v in run_attrs.items() if k.startswith("n_")})
    ds.attrs.update({"title": "vertexpulse replay of a tracked tissue",
                     "Conventions": "CF-1.8 UGRID-1.0", "source": tracked.source,
                     "E1": e1, "E2": e2, "E_frames": f"{frames[0]}..{frames[-1]}" if frames
                     else "", "E_frames_skipped": int(skipped), "t_final_h": rep.t_final,
                     "space": tracked.space,
                     "length_units": lu, "time_units": tu,
                     "only_cell": -1 if rep.only_cell is None else rep.only_cell,
                     "pulse_handling": rep.pulse_handling,
                     "border_interpolation": rep.border, "pulse_kinks": rep.pulse_kinks,
                     "free_vertices": "only_cell" if rep.only_cell is not None
                     else rep.free_mode})
    if sphere:
        ds.attrs["sphere_radius_um"] = float(tracked.radius)
    for k, v in asdict(rep.parameters).items():
        ds.attrs[f"param_{k}"] = v
    _add_t1(ds, rep, traj, nt, t1)
    return traj, ds


def synthetic_tracks(parameters: ReplayParameters = ReplayParameters(), *, n_cells: int = 60,
                     radius: float = 600.0, cap_angle: float = 0.45, seed=0, pulse_table=None,
                     n_pulses: int = 3, t_final: float = 4.0, frame_dt: float = 0.2,
                     spread: float = 0.02, noise: float = 0.0,
                     options: SolverOptions | None = None, space: str = "sphere",
                     edge: float = 10.0, shear: float = 0.0,
                     t1: bool = False) -> TrackedTissue:
    """Tracks made by the model itself on a generated tissue (tests, twin experiments and the
    round trip through images, no data needed).

    On the sphere, a cap (:func:`~vertexpulse.tissue.spherical_cap_tissue`) has its border
    cells' vertices prescribed; they spread over the sphere as ``theta(t) = theta(0) (1 +
    spread t)`` (polar angle about the cap's axis). On the plane, a Voronoi patch
    (:func:`~vertexpulse.tissue.voronoi_patch`, scaled to a mean edge of about ``edge``) has its
    border cells' vertices prescribed; they spread from the patch's centroid as
    ``x(t) = c + (x(0) - c) (1 + spread t)``, and are sheared (convergent extension, area kept)
    by ``diag(1 + shear t, 1 / (1 + shear t))``. Frames are ``frame_dt`` apart. The other vertices
    are moved by :func:`replay` with ``parameters`` and the pulses (with the model's own T1
    transitions when ``t1``: the tracks then have a topology per frame, vertex ids kept through
    each swap), and the measured areas and perimeters are the simulated ones times
    ``1 + noise * N(0, 1)`` (independent per frame and cell).

    Parameters
    ----------
    parameters : ReplayParameters
    n_cells, radius, cap_angle, seed
        Of the cap or patch (radius in µm; ``seed`` also draws the pulses and the noise).
    pulse_table : structured ndarray of :data:`~vertexpulse.tracking.tissue.PULSE_DTYPE`, optional
        Default: ``n_pulses`` pulses on distinct inner cells, ``t0`` uniform in
        ``[0.2, t_final - 2]`` h, ``dT = 1.6`` h, ``C1 = 0.4`` /h, fraction 0.5.
    t_final, frame_dt : float
        Hours.
    spread : float
        Rate [1/h] of the border's spreading.
    noise : float or (float, float)
        Relative measurement noise of areas and perimeters (one value for both, or a pair;
        the killifish data scatter by about 2.4 % in area and 1.1 % in perimeter about a
        smooth curve, see ``studies/killifish_fit``).
    options : SolverOptions, optional
        Of the generating run (default: :data:`REPLAY_OPTIONS` on the sphere,
        :data:`PLANE_REPLAY_OPTIONS` on the plane).
    space : {"sphere", "plane"}
    edge : float
        Plane: the patch's length scale [µm] (the side of a regular hexagon of its mean area).
    shear : float
        Plane: rate [1/h] of the border's pure shear (x stretched, y compressed), which makes
        the inner cells rearrange (T1s with ``t1``).
    t1 : bool
        T1 transitions in the generating run (default off: the tracks keep one topology, and an
        edge collapse fails the run).

    Returns
    -------
    TrackedTissue
        ``source = "synthetic"``, with ``pulses["perimeter"]`` (or ``["area"]`` for medial
        activity, the table either way under ``"perimeter"`` too, as the loader's default).

    Raises
    ------
    SolverError
        If the generating run fails.
    """
    check_choice("space", space, ("sphere", "plane"), ReplayError)
    if options is None:
        options = REPLAY_OPTIONS if space == "sphere" else PLANE_REPLAY_OPTIONS
    rng = np.random.default_rng(seed)
    times = np.arange(0.0, t_final + 0.5 * frame_dt, frame_dt)
    if space == "sphere":
        tissue = spherical_cap_tissue(n_cells, radius=radius, cap_angle=cap_angle, seed=rng)
        r0 = tissue.vertices
        pos = np.repeat(r0[None], len(times), axis=0)
        pv = tissue.prescribed
        theta0 = np.arccos(np.clip(r0[pv, 2] / radius, -1, 1))
        phi = np.arctan2(r0[pv, 1], r0[pv, 0])
        for k, t in enumerate(times):
            th = theta0 * (1.0 + spread * t)
            pos[k, pv] = radius * np.stack([np.sin(th) * np.cos(phi), np.sin(th) * np.sin(phi),
                                            np.cos(th)], axis=1)
    else:
        tissue = voronoi_patch(n_cells, seed=rng)
        r0 = tissue.vertices * float(edge)
        pos = np.repeat(r0[None], len(times), axis=0)
        # the generating run prescribes the patch's outline only (the border cells' inner
        # vertices move by the model); the tracks prescribe the border cells' vertices
        _, pv = border_cells_from_edges(tissue.topology.cells())
        centre = r0.mean(axis=0)
        for k, t in enumerate(times):
            stretch = np.array([1.0 + shear * t, 1.0 / (1.0 + shear * t)])
            pos[k, pv] = centre + (r0[pv] - centre) * (1.0 + spread * t) * stretch
    topo = tissue.topology
    cells = topo.cells()
    pre = validate_tracks(times, pos, cells, pv, source="synthetic", space=space)
    if pulse_table is None:
        inner = pre.inner_cells
        if space == "plane":        # the cells that are inner in the tracks returned
            inner = np.setdiff1d(np.arange(len(cells)), border_cells_from_edges(cells)[0])
        n = min(int(n_pulses), len(inner))
        chosen = rng.choice(inner, size=n, replace=False)
        pulse_table = np.zeros(n, dtype=PULSE_DTYPE)
        for i, c in enumerate(chosen):
            pulse_table[i] = (int(c), float(rng.uniform(0.2, max(0.2, t_final - 2.0))), 1.6,
                              True, 0.4, 0.5)
    rep = build_replay(pre, parameters, t_final=float(times[-1]), pulse_table=pulse_table)
    traj, ds = replay(rep, options, t1=T1Options(enabled=bool(t1)))
    if not traj.success:
        raise SolverError(f"synthetic tracks: the generating run failed: {traj.message}")
    areas = np.asarray(ds["area"].values, dtype=float)
    perims = np.asarray(ds["perimeter"].values, dtype=float)
    noise_a, noise_p = (noise, noise) if np.ndim(noise) == 0 else noise
    if noise_a:
        areas = areas * (1.0 + noise_a * rng.standard_normal(areas.shape))
    if noise_p:
        perims = perims * (1.0 + noise_p * rng.standard_normal(perims.shape))
    key = "perimeter" if parameters.activity == "perimeter" else "area"
    pulses = {"perimeter": pulse_table, key: pulse_table}
    frame_cells = None
    if t1 and ds.attrs["n_t1"]:
        verts = np.asarray(ds["topology_cell_vertices"].values)
        frame_cells = [[row[row >= 0] for row in verts[i]]
                       for i in np.asarray(ds["time_topology"].values)]
    border_cells = pre.border_cells
    if space == "plane":
        border_cells, _ = border_cells_from_edges(cells)
        pv = np.unique(np.concatenate([cells[c] for c in border_cells]))
    return validate_tracks(times, np.asarray(ds["position"].values, dtype=float), cells, pv,
                           border_cells=border_cells, areas=areas, perimeters=perims,
                           pulses=pulses, source="synthetic", space=space,
                           frame_cells=frame_cells)
