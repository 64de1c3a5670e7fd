"""The one result type of a run, and its one conversion to labelled data.

:class:`Trajectory` holds what the driver recorded (times, states, status, message, counters,
segments). :meth:`Trajectory.to_xarray` is the only way into an ``xarray.Dataset``; file writing
lives in :mod:`vertexpulse.io`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import sksundae

from vertexpulse._meta import __version__
from vertexpulse.io.formats import INDEX_DTYPE, index_attrs, mesh_dataset, model_units

__all__ = ["Segment", "T1Event", "Trajectory", "t1_variables", "T1_VERTEX_DIM", "T1_CELL_DIM"]

#: The dimension of ``t1_vertices``: the two vertices of the swapped edge.
T1_VERTEX_DIM = "t1_vertex"
#: The dimension of ``t1_cells``: the four cells of a T1 by role (two that lose the junction,
#: then two that gain it).
T1_CELL_DIM = "t1_cell_role"


@dataclass(frozen=True)
class Segment:
    """One smooth piece of a run: ``[t_start, t_end]``, its internal steps and why it ended."""

    t_start: float
    t_end: float
    steps: int
    reason: str


@dataclass(frozen=True)
class T1Event:
    """One T1 transition of a run, in the model's own vertex and cell ids (those of the
    dataset of :meth:`Trajectory.to_xarray`); :meth:`named` gives them in other ids (a replay's
    tracked tissue: the model's ``vertex_ids``/``cell_ids``).

    Attributes
    ----------
    time : float
    vertices : tuple of int, length 2
        The swapped edge's vertices (they carry the new edge).
    cells : tuple of int, length 4
        The two cells that lose the junction, then the two that gain it.
    reversal : bool
        An earlier T1 of the run involved the same four cells.
    flip_flop : bool
        The edge was made by the previous T1 on these cells and shrank below ``l_T1`` again
        before growing past ``l_new``.
    """

    time: float
    vertices: tuple
    cells: tuple
    reversal: bool
    flip_flop: bool = False

    def named(self, vertex_ids=None, cell_ids=None) -> "T1Event":
        """The event with its vertices and cells renamed through ``vertex_ids``/``cell_ids``
        (arrays indexed by the model's ids; None keeps them)."""
        def ren(ids, xs):
            return tuple(int(x if ids is None else ids[x]) for x in xs)
        return T1Event(self.time, ren(vertex_ids, self.vertices), ren(cell_ids, self.cells),
                       self.reversal, self.flip_flop)


def t1_variables(events, time_units: str = "tau", ids: str = "") -> dict:
    """The dataset variables of T1 events, dimension ``t1``: ``t1_time``, ``t1_vertices``
    (t1, t1_vertex), ``t1_cells`` (t1, t1_cell_role: the two cells that lose the junction, then
    the two that gain it), ``t1_reversal`` and ``t1_flip_flop`` (0/1 flags). The ids are int32
    with ``_FillValue = -1`` (:func:`~vertexpulse.io.formats.index_attrs`); the flags carry
    ``flag_values``/``flag_meanings`` and no ``units``.

    Parameters
    ----------
    events : sequence of T1Event
        In the ids the dataset uses (:meth:`T1Event.named`).
    time_units : str
        ``"tau"`` for a run (the model's time unit), the tracked tissue's ``"h"`` or
        ``"frame"`` for a replay.
    ids : str
        Whose ids they are, for the long names (e.g. ``"tracked "``).

    Returns
    -------
    dict of str -> (dims, values, attrs)
    """
    n = len(events)
    flags = {"flag_values": np.array([0, 1], "i1")}
    return {
        "t1_time": (("t1",), np.array([e.time for e in events], dtype=float),
                    {"units": time_units, "long_name": "time of the T1 transition"}),
        "t1_vertices": (("t1", T1_VERTEX_DIM),
                        np.array([e.vertices for e in events], dtype=INDEX_DTYPE).reshape(n, 2),
                        index_attrs(f"{ids}vertices of the swapped edge (they carry the new "
                                    "edge)")),
        "t1_cells": (("t1", T1_CELL_DIM),
                     np.array([e.cells for e in events], dtype=INDEX_DTYPE).reshape(n, 4),
                     index_attrs(f"{ids}cells: the two that lose the junction, then the two "
                                 "that gain it")),
        "t1_reversal": (("t1",), np.array([e.reversal for e in events], dtype=np.int8),
                        {"long_name": "an earlier T1 involved the same four cells", **flags,
                         "flag_meanings": "new reversal"}),
        "t1_flip_flop": (("t1",), np.array([e.flip_flop for e in events], dtype=np.int8),
                         {"long_name": "the edge made by the previous T1 on these cells "
                                       "shrank back before growing past l_new", **flags,
                          "flag_meanings": "no flip_flop"}),
    }


@dataclass(eq=False)
class Trajectory:
    """A run: states at the output times, with status and counters.

    Attributes
    ----------
    model : VertexModel
    options : SolverOptions
    times : ndarray of shape (T,)
    states : ndarray of shape (T, n_states)
    status : {"success", "failed"}
    message : str
    counters : dict
        ``steps``, ``rhs_evals``, ``jac_evals``, ``segments`` and, for GMRES, ``prec_setups`` and
        ``prec_solves``.
    segments : list of Segment
    wall_time : float
        Seconds spent in the time loop.
    max_drift : float
        Constrained models (the sphere): the largest ``| |r_i| - R | / R`` of a free vertex at
        the solver's accepted steps, before any projection (0 in the plane).
    t1_events : list of T1Event
        The T1 transitions, in time order.
    n_flip_flops : int
        How many of them were flip-flops.
    topologies : list of (float, model)
        Every topology of the run: the time it came into force and the model on it (the first
        is ``(t_start, model)``).
    time_topology : ndarray of int, shape (T,)
        Index into ``topologies`` of the topology in force at each output (the one before the
        T1 at an output that coincides with one).
    warnings : list of str
        What the run warned about and survived (the first T1 flip-flop), in the order said;
        the dataset's ``warnings`` attribute.
    """

    model: object
    options: object
    times: np.ndarray
    states: np.ndarray
    status: str
    message: str
    counters: dict
    segments: list = field(default_factory=list)
    wall_time: float = 0.0
    max_drift: float = 0.0
    t1_events: list = field(default_factory=list)
    n_flip_flops: int = 0
    topologies: list = field(default_factory=list)
    time_topology: np.ndarray | None = None
    warnings: list = field(default_factory=list)

    def __post_init__(self):
        if not self.topologies:
            self.topologies = [(float(self.times[0]) if len(self.times) else 0.0, self.model)]
        if self.time_topology is None:
            self.time_topology = np.zeros(len(self.times), dtype=np.int64)

    def model_at(self, k: int):
        """The model (topology) in force at output ``k``."""
        return self.topologies[int(self.time_topology[k])][1]

    @property
    def success(self) -> bool:
        return self.status == "success"

    @cached_property
    def positions(self) -> np.ndarray:
        """All vertex positions, shape (T, V, dim) (prescribed vertices included)."""
        m = self.model
        return np.stack([m.positions(t, y).copy() for t, y in zip(self.times, self.states)]) \
            if len(self.times) else np.zeros((0, m.tissue.n_vertices, m.tissue.space.dim))

    @cached_property
    def references(self) -> tuple[np.ndarray, np.ndarray]:
        """``A0`` and ``P0`` at the output times, each of shape (T, C)."""
        m = self.model
        out_a, out_p = [], []
        for t, y in zip(self.times, self.states):
            a_c, p_c = m.constant_references(t)
            lay = m.layout
            out_a.append(y[lay.A0] if lay.evolve_A0 else a_c)
            out_p.append(y[lay.P0] if lay.evolve_P0 else p_c)
        C = m.tissue.n_cells
        return (np.asarray(out_a).reshape(-1, C), np.asarray(out_p).reshape(-1, C))

    def cell_measures(self, shape_method: str = "area") -> dict[str, np.ndarray]:
        """Per-time cell area, perimeter, anisotropy and the energy.

        Returns
        -------
        dict
            ``area``, ``perimeter``, ``anisotropy`` of shape (T, C) and ``energy`` (T,).
        """
        m = self.model
        A0, P0 = self.references
        areas, perims, qs, es = [], [], [], []
        for k, r in enumerate(self.positions):
            m = self.model_at(k)
            st = m.energy.evaluate(r, A0[k], P0[k])
            areas.append(st.geometry.area)
            perims.append(st.geometry.perimeter)
            qs.append(m.shape(r, shape_method))
            es.append(st.energy)
        C = m.tissue.n_cells
        return {"area": np.asarray(areas).reshape(-1, C),
                "perimeter": np.asarray(perims).reshape(-1, C),
                "anisotropy": np.asarray(qs).reshape(-1, C), "energy": np.asarray(es)}

    def to_xarray(self, scene_toml: str | None = None, seed: int | None = None,
                  shape_method: str = "area"):
        """The run as a labelled ``xarray.Dataset`` (see the README's output format).

        The UGRID mesh is the tissue at ``t = 0``. T1 transitions and the topology over time, in
        the dataset's own vertex and cell ids: ``t1_time`` (t1), ``t1_vertices``
        (t1, t1_vertex), ``t1_cells`` (t1, t1_cell_role: the two cells that lose the junction,
        then the two that gain it), ``t1_reversal`` and ``t1_flip_flop`` (t1, 0/1 flags);
        ``topology_time`` (topology), ``topology_cell_vertices`` (topology, cell, corner; padded
        with -1),
        ``topology_cell_shifts`` (topology, cell, corner, spatial; periodic box only) and
        ``time_topology`` (time: the index of the topology in force at each output); attributes
        ``n_t1`` and ``n_flip_flops`` (the rows of ``t1`` and the rows flagged
        ``t1_flip_flop``). A run without T1s has an empty ``t1`` dimension and one topology.

        Units. A run is nondimensional (model note, "Units"), and its ``units`` attributes say
        in which scale: products of powers of the symbols ``a_hex`` (length: the side of the
        regular hexagon), ``tau`` (time: 1/(mu K_A a_hex^2)) and ``E_hex`` (energy:
        K_A a_hex^4), e.g. ``cell_area`` in ``"a_hex^2"``, ``time`` in ``"tau"``. The dataset
        attributes ``units_system`` and ``units_definitions`` define the symbols
        (:func:`~vertexpulse.io.formats.model_units`). No unit library knows them, so udunits
        or pint refuse such a ``units`` instead of misreading it (``"1"`` would read as
        dimensionless, ``"a"`` as a year); ``"1"`` is kept for true ratios (``cell_anisotropy``,
        ``constraint_drift``). Flags, ids, indices and counts carry no ``units``; every id
        variable is int32 with ``_FillValue = -1``.

        Parameters
        ----------
        scene_toml : str, optional
            The resolved scene, stored as the ``scene`` attribute.
        seed : int, optional
        shape_method : {"area", "vertex", "edge"}
            Ellipse fit used for ``cell_anisotropy``.
        """

        m = self.model
        tissue = m.tissue
        meas = self.cell_measures(shape_method)
        A0, P0 = self.references
        dims_c = ("time", "cell")
        cell_attrs = {"mesh": "mesh", "location": "face"}
        ds = mesh_dataset(tissue)
        spatial = ["x", "y", "z"][: tissue.space.dim]
        ds = ds.assign_coords(time=("time", self.times, {"units": "tau", "long_name": "time",
                                                           "axis": "T"}))
        if "spatial" not in ds.coords:
            ds = ds.assign_coords(spatial=("spatial", spatial))
        # collected, then added in one merge (an assignment each aligned the whole dataset:
        # ~40 ms a run of 41 outputs, more than its integration)
        var = {}
        var["position"] = (("time", "vertex", "spatial"), self.positions,
                           {"units": "a_hex", "long_name": "vertex position (unwrapped)"})
        var["cell_area"] = (dims_c, meas["area"], {"units": "a_hex^2", "long_name": "cell area",
                                                   **cell_attrs})
        var["cell_perimeter"] = (dims_c, meas["perimeter"], {"units": "a_hex",
                                                             "long_name": "cell perimeter",
                                                             **cell_attrs})
        var["cell_anisotropy"] = (dims_c, meas["anisotropy"], {
            "units": "1", "long_name": f"cell anisotropy b/a (ellipse fit: {shape_method})",
            **cell_attrs})
        var["A0"] = (dims_c, A0, {"units": "a_hex^2", "long_name": "reference area",
                                  **cell_attrs})
        var["P0"] = (dims_c, P0, {"units": "a_hex", "long_name": "reference perimeter",
                                  **cell_attrs})
        var["energy"] = (("time",), meas["energy"], {"units": "E_hex",
                                                     "long_name": "vertex-model energy (Eq. 1)"})
        var["segment_start"] = (("segment",), [s.t_start for s in self.segments],
                                {"units": "tau", "long_name": "segment start time"})
        var["segment_end"] = (("segment",), [s.t_end for s in self.segments],
                              {"units": "tau", "long_name": "segment end time"})
        var["segment_steps"] = (("segment",), np.array([s.steps for s in self.segments],
                                                       dtype=np.int64),
                                {"long_name": "internal steps in the segment"})
        targets = np.zeros(tissue.n_cells, dtype=np.int8)
        targets[list(m.protocol.target_cells)] = 1
        var["target"] = (("cell",), targets, {"long_name": "target of the step "
                                              "activity", "flag_values": np.array([0, 1], "i1"),
                                              "flag_meanings": "passive target", **cell_attrs})
        attrs = self.run_attributes()
        if m.constrained:
            var["constraint_drift"] = (("time",), np.array(
                [m.drift(y) for y in self.states]).reshape(len(self.times)), {
                "units": "1", "long_name": "largest | |r_i| - R | / R of a free vertex at the "
                                           "output (after any projection)"})
        var.update(self._t1_variables(attrs))
        ds = model_units(ds.assign(var))
        if seed is not None:
            attrs["seed"] = int(seed)
        if scene_toml is not None:
            attrs["scene"] = scene_toml
        ds.attrs.update(attrs)
        return ds

    def run_attributes(self) -> dict:
        """The run's dataset attributes: title, conventions, units, versions, solver settings,
        status and message, wall time, state layout, the counters as ``n_<name>`` and, on the
        sphere, the drift control and the largest drift (no T1 counts: :meth:`to_xarray` adds
        them with the T1 variables)."""
        m, opt = self.model, self.options
        attrs = {
            "title": "vertexpulse run",
            "Conventions": "CF-1.8 UGRID-1.0",
            "length_unit": LENGTH_UNIT,
            "time_unit": TIME_UNIT,
            "energy_unit": ENERGY_UNIT,
            "vertexpulse_version": __version__,
            "sksundae_version": sksundae.__version__,
            "sundials_version": str(sksundae.SUNDIALS_VERSION),
            "solver": opt.label,
            "solver_method": opt.method,
            "linear_solver": opt.linear_solver,
            "preconditioner": opt.preconditioner,
            "rtol": opt.rtol,
            "atol": opt.atol,
            "dt": opt.dt,
            "status": self.status,
            "message": self.message,
            "wall_time_s": self.wall_time,
            "state_layout": m.layout.describe(),
        }
        for k, v in self.counters.items():
            attrs[f"n_{k}"] = int(v)
        if m.constrained:
            attrs["drift_control"] = opt.drift_control
            attrs["max_constraint_drift"] = float(self.max_drift)
            if opt.drift_control == "stabilise":
                attrs["stabilisation"] = float(opt.stabilisation)
        return attrs

    def _t1_variables(self, attrs) -> dict:
        """The T1s (dimension ``t1``) and the topologies over time (dimension ``topology``), as
        ``name -> (dims, values, attrs)``; their counts go into ``attrs``."""
        ev = self.t1_events
        n = len(ev)
        var = t1_variables(ev)
        topos = [m.topology for _, m in self.topologies]
        kmax = max(int(tp.cell_sizes.max()) for tp in topos)
        C = topos[0].n_cells
        verts = -np.ones((len(topos), C, kmax), dtype=INDEX_DTYPE)
        periodic = bool(getattr(self.model.tissue.space, "periodic", False))
        shifts = np.zeros((len(topos), C, kmax, 2), dtype=INDEX_DTYPE)
        for i, tp in enumerate(topos):
            col = np.arange(tp.n_corners) - tp.corner_first
            verts[i, tp.corner_cell, col] = tp.corner_vertex
            shifts[i, tp.corner_cell, col] = tp.corner_shift
        var["topology_time"] = (("topology",), np.array([t for t, _ in self.topologies],
                                                        dtype=float),
                                {"units": "tau", "long_name": "time from which the topology holds"})
        var["topology_cell_vertices"] = (("topology", "cell", "corner"), verts, index_attrs(
            "counter-clockwise vertices of each cell, padded with -1", mesh="mesh",
            location="face"))
        if periodic:
            var["topology_cell_shifts"] = (("topology", "cell", "corner", "spatial"), shifts, {
                "long_name": "periodic image shift of each corner, padded with 0"})
        var["time_topology"] = (("time",), np.asarray(self.time_topology, dtype=INDEX_DTYPE),
                                index_attrs("index of the topology in force at the output"))
        attrs["n_t1"] = n
        attrs["n_flip_flops"] = int(self.n_flip_flops)
        attrs["warnings"] = "\n".join(self.warnings)
        return var


#: What a length of 1 is in a run dataset (model note, "Units").
LENGTH_UNIT = ("a (units symbol a_hex), the side of the regular hexagon of the reference tissue: "
               "a cell of the default tissues has mean area 3 sqrt(3)/2 a^2 (lengths, areas and "
               "perimeters are in units of a, a^2 and a)")
#: What a time of 1 is in a run dataset (model note, "Units": overdamped dynamics, mobility 1).
TIME_UNIT = ("tau = 1/(mu k a^2): the mobility mu = 1 and k the unit of mechanics.K_A (K_A = 1 "
             "in the model note); overdamped dynamics dr/dt = -dE/dr")
#: What an energy of 1 is in a run dataset.
ENERGY_UNIT = ("E_hex = k a^4 (mechanics.K_A, K_P and J are in units of k, k a^2 and k a^3: "
               "p = K_P/(a^2 K_A), j = J/(a^3 K_A) in the model note)")

