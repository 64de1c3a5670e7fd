"""The compiled (numba) kernels against the numpy reference path of
:meth:`vertexpulse.physics.VertexEnergy.evaluate`: every geometry array, the energy and the
gradient to 1e-12 relative, the gradient against central finite differences, the Hessian values
(from a compiled state, and compiled), the Hessian-vector product and the edge lengths, the
selection (argument, environment variable, recorded fallback), and integrations on the plane and
the sphere that agree with the numpy path within the solver's tolerance."""

from __future__ import annotations

import functools
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path
from dataclasses import dataclass

import numpy as np
import pytest

from vertexpulse import (Protocol, Pulse, SolverOptions, Tissue, VertexEnergy, VertexModel,
                         integrate)
from vertexpulse.physics import KERNELS_ENV
from vertexpulse.space import Plane
from vertexpulse.tissue import builders, spherical_cap_tissue

kernels = pytest.importorskip("vertexpulse.physics.kernels")

#: relative agreement of the compiled path with numpy (round-off of a different sum order)
REL = 1e-12
PLANAR_FIELDS = ("edge", "length", "unit", "area", "perimeter", "grad_area", "grad_perimeter")
SPHERE_FIELDS = PLANAR_FIELDS + ("normal", "centroid", "vector_area")


def short_edge_tissue() -> Tissue:
    """The 48-cell noisy periodic tissue with one edge shrunk to 1e-4 (about to T1)."""
    t = builders.regular_tissue(6, 8, seed=1)
    topo = t.topology
    off = t.corner_offsets
    r = np.array(t.vertices)
    k = 0
    kn = topo.corner_next[k]
    va, vb = topo.corner_vertex[k], topo.corner_vertex[kn]
    pa, pb = r[va] + off[k], r[vb] + off[kn]
    mid = 0.5 * (pa + pb)
    d = 0.5e-4 * (pb - pa) / np.linalg.norm(pb - pa)
    r[va] = mid - d - off[k]
    r[vb] = mid + d - off[kn]
    return t.with_vertices(r)


TISSUES = {
    "hex48": lambda: builders.regular_tissue(6, 8, seed=1),
    "hex494": lambda: builders.regular_tissue(19, 26, seed=1),
    "voronoi": lambda: builders.voronoi_tissue(48, seed=1),
    "border": lambda: builders.flower(0.05, 5),           # open plane: lambda per corner
    "short-edge": short_edge_tissue,
    "sphere-cap": lambda: spherical_cap_tissue(40, seed=2),
}


@functools.cache
def tissue(name: str) -> Tissue:
    """The tissue ``name`` of :data:`TISSUES`, built once (tissues are immutable)."""
    return TISSUES[name]()


@pytest.fixture(scope="module", params=list(TISSUES))
def case(request):
    return request.param, tissue(request.param)


def references(tissue):
    """A0, P0 = 0.9 x the areas, 1.1 x the perimeters (every force term non-zero)."""
    g = tissue.space.geometry(tissue.corner_positions(), tissue.topology)
    return 0.9 * g.area, 1.1 * g.perimeter


def energies(tissue, moduli: str, J: float = 0.3):
    """The same energy on both paths; moduli ``"scalar"`` or ``"per-cell"``."""
    if moduli == "scalar":
        kw = dict(K_A=1.0, K_P=0.5, J=J)
    else:
        rng = np.random.default_rng(7)
        C = tissue.n_cells
        kw = dict(K_A=rng.uniform(0.5, 2.0, C), K_P=rng.uniform(0.1, 1.0, C), J=J)
    return VertexEnergy(tissue, kernels="numpy", **kw), VertexEnergy(tissue, kernels="numba",
                                                                       **kw)


def max_rel(a, b) -> float:
    """``max |a - b| / max |b|`` (0 when both vanish)."""
    a, b = np.asarray(a), np.asarray(b)
    scale = np.abs(b).max()
    return float(np.abs(a - b).max() / scale) if scale > 0 else float(np.abs(a).max())


def perturbed(tissue, seed=3, size=0.01):
    rng = np.random.default_rng(seed)
    return tissue.vertices + size * rng.standard_normal(tissue.vertices.shape)


@pytest.mark.parametrize("J", [0.0, 0.3])
@pytest.mark.parametrize("moduli", ["scalar", "per-cell"])
def test_compiled_state_equals_numpy(case, moduli, J):
    name, t = case
    ref, nb = energies(t, moduli, J)
    assert (ref.kernels, nb.kernels, nb.kernels_note) == ("numpy", "numba", None)
    A0, P0 = references(t)
    r = t.vertices if name == "short-edge" else perturbed(t)
    s0, s1 = ref.evaluate(r, A0, P0), nb.evaluate(r, A0, P0)
    fields = SPHERE_FIELDS if t.space.dim == 3 else PLANAR_FIELDS
    for f in fields:
        a, b = getattr(s1.geometry, f), getattr(s0.geometry, f)
        assert a.shape == b.shape and a.dtype == b.dtype, f
        assert max_rel(a, b) <= REL, (f, max_rel(a, b))
    assert type(s1.geometry) is type(s0.geometry)
    for f in ("gradient", "corner_gradient", "area_residual", "perimeter_residual"):
        assert max_rel(getattr(s1, f), getattr(s0, f)) <= REL, f
    assert abs(s1.energy - s0.energy) <= REL * abs(s0.energy)
    if name == "short-edge":
        assert s1.geometry.length.min() == pytest.approx(1e-4, rel=1e-6)
    # the Hessian from a compiled state is the Hessian, and so is the compiled Hessian (plane,
    # box and sphere), into ``out`` and scaled as the model asks for it
    h0 = ref.hessian_values(s0)
    assert max_rel(ref.hessian_values(s1), h0) <= REL
    assert max_rel(nb.hessian_values(s1), h0) <= REL
    buf = np.full(len(h0) + 3, np.nan)
    nb.hessian_values(s1, out=buf[:len(h0)], scale=-1.0)
    assert max_rel(buf[:len(h0)], -h0) <= REL and np.isnan(buf[len(h0):]).all()
    with pytest.raises(ValueError, match="out must be"):
        nb.hessian_values(s1, out=buf[1:])
    # fresh arrays: a later call does not overwrite a kept state
    g = s1.gradient.copy()
    nb.evaluate(r + 0.01, A0, P0)
    assert np.array_equal(s1.gradient, g)


def test_line_tension_per_corner_on_border():
    """On an open patch border edges carry J, inner edges J / 2 (each edge counts once)."""
    t = builders.flower(0.05, 5)
    ref, nb = energies(t, "per-cell", 0.3)
    lam = nb.line_tension
    assert set(np.round(lam, 12)) == {0.15, 0.3}
    A0, P0 = references(t)
    r = perturbed(t)
    assert max_rel(nb.gradient(r, A0, P0), ref.gradient(r, A0, P0)) <= REL


@pytest.mark.parametrize("name", ["hex48", "border", "sphere-cap"])
def test_compiled_gradient_against_finite_differences(name):
    t = tissue(name)
    _, nb = energies(t, "per-cell")
    A0, P0 = references(t)
    r = perturbed(t)
    g = nb.gradient(r, A0, P0)
    x, h = r.ravel(), 1e-6

    def energy(dx):
        return nb.energy((x + dx).reshape(r.shape), A0, P0)

    fd = np.array([(energy(h * e) - energy(-h * e)) / (2 * h) for e in np.eye(x.size)])
    assert max_rel(g.ravel(), fd) < 1e-7


def test_selection_by_environment(monkeypatch):
    """The compiled kernels are the default (unset or empty variable); numpy on request."""
    t = builders.flower()
    monkeypatch.delenv(KERNELS_ENV, raising=False)
    en = VertexEnergy(t)
    assert (en.kernels, en.kernels_requested, en.kernels_note) == ("numba", "numba", None)
    monkeypatch.setenv(KERNELS_ENV, "")
    assert VertexEnergy(t).kernels == "numba"
    monkeypatch.setenv(KERNELS_ENV, "numpy")
    en = VertexEnergy(t)
    assert (en.kernels, en.kernels_requested) == ("numpy", "numpy")
    assert VertexEnergy(t, kernels="numba").kernels == "numba"      # the argument wins
    monkeypatch.setenv(KERNELS_ENV, "numba")
    en = VertexEnergy(t)
    assert (en.kernels, en.kernels_requested) == ("numba", "numba")
    assert VertexEnergy(t, kernels="numpy").kernels == "numpy"      # the argument wins
    monkeypatch.setenv(KERNELS_ENV, "fortran")
    with pytest.raises(ValueError, match=r"VERTEXPULSE_KERNELS = 'fortran'.*'numpy', 'numba'"):
        VertexEnergy(t)
    with pytest.raises(ValueError, match=r"kernels = 'Numba'"):
        VertexEnergy(t, kernels="Numba")


@dataclass(frozen=True)
class _OtherPlane(Plane):
    """A space without a compiled kernel (its geometry could differ from the plane's)."""


def test_space_without_kernel_is_recorded():
    t0 = builders.flower(0.05, 5)
    t = Tissue(t0.topology, t0.vertices, _OtherPlane())
    en = VertexEnergy(t, 1.0, 0.5, 0.3, kernels="numba")
    assert (en.kernels, en.kernels_requested) == ("numpy", "numba")
    assert "no numba kernel for _OtherPlane" in en.kernels_note
    A0, P0 = references(t)
    ref = VertexEnergy(t0, 1.0, 0.5, 0.3, kernels="numpy")
    assert np.array_equal(en.gradient(t.vertices, A0, P0), ref.gradient(t.vertices, A0, P0))


def test_replaced_line_tension_is_followed():
    """A line tension assigned after construction (a new array, as ``tests/test_sphere.py``
    does, or a list) is what both paths use."""
    t = tissue("sphere-cap")
    ref, nb = energies(t, "scalar", J=0.0)
    A0, P0 = references(t)
    r = perturbed(t)
    K = t.topology.n_corners
    for lam in (np.full(K, 0.2), list(np.linspace(0.1, 0.3, K))):
        ref.line_tension = np.asarray(lam, dtype=float)
        nb.line_tension = lam
        s0, s1 = ref.evaluate(r, A0, P0), nb.evaluate(r, A0, P0)
        assert max_rel(s1.gradient, s0.gradient) <= REL
        assert abs(s1.energy - s0.energy) <= REL * abs(s0.energy)


def test_compiled_energy_pickles():
    t = builders.regular_tissue(6, 8, seed=1)
    _, nb = energies(t, "scalar")
    back = pickle.loads(pickle.dumps(nb))
    assert back.kernels == "numba"
    A0, P0 = references(t)
    assert np.array_equal(back.gradient(t.vertices, A0, P0), nb.gradient(t.vertices, A0, P0))


def test_bad_positions_are_refused():
    t = builders.flower()
    _, nb = energies(t, "scalar")
    A0, P0 = references(t)
    with pytest.raises(ValueError, match="expected vertex positions"):
        nb.evaluate(t.vertices[:-1], A0, P0)


def _runs_agree(tissue, energy_kw, protocol, opt, times):
    """Integrate with both kernels; the largest difference in units of the solver's tolerance,
    ``|y_numba - y_numpy| / (atol + rtol |y_numpy|)``, and how far the state moved."""
    runs = {}
    for k in ("numpy", "numba"):
        model = VertexModel(tissue, VertexEnergy(tissue, kernels=k, **energy_kw), protocol)
        assert model.energy.kernels == k
        tr = integrate(model, opt, times)
        assert tr.success, tr.message
        runs[k] = np.asarray(tr.states)
    ref = runs["numpy"]
    err = np.abs(runs["numba"] - ref) / (opt.atol + opt.rtol * np.abs(ref))
    return err.max(), np.abs(ref[-1] - ref[0]).max()


@pytest.mark.parametrize("opt", [SolverOptions(),
                                 SolverOptions(method="cvode-bdf", linear_solver="sparse")],
                         ids=lambda o: o.label)
def test_dynamics_agree_within_solver_tolerance(opt):
    """The default solver (rtol = atol = 1e-6), and BDF with the sparse Jacobian (the compiled
    Hessian values), on a 48-cell periodic tissue with a perimeter step and plasticity: the
    compiled path's trajectory is the numpy path's within the solver's tolerance
    (error / (atol + rtol |y|) <= 1 at every output; measured: 2e-9). The two differ by
    round-off only, which the adaptive steps may amplify, never to the tolerance's size."""
    err, moved = _runs_agree(
        builders.regular_tissue(6, 8, seed=3), dict(K_A=1.0, K_P=0.5, J=0.1),
        Protocol(t_final=2.0, t_relax=1.0, target_cells=(20,), alpha_P=0.5, nu_P=0.5),
        opt, np.linspace(0.0, 2.0, 9))
    assert err <= 1.0, err
    assert moved > 1e-2                                    # the tissue did move


def test_sphere_dynamics_agree_within_solver_tolerance():
    """IDA (the replay's solver, rtol = atol = 1e-6) on a spherical cap with pulses and
    plasticity (A0, P0 states; border vertices fixed): numba and numpy agree within the
    solver's tolerance, as on the plane (measured: 3e-9)."""
    protocol = Protocol(t_final=1.0, nu_A=0.5, m_A=0.05,
                        pulses=(Pulse(3, "P", 0.1, 0.8, 0.5), Pulse(10, "A", 0.2, 0.6, 0.5)))
    err, moved = _runs_agree(
        spherical_cap_tissue(60, radius=3.0, cap_angle=0.9, seed=1),
        dict(K_A=1.0, K_P=0.7, J=0.2), protocol,
        SolverOptions(method="ida", linear_solver="sparse"), np.linspace(0.0, 1.0, 6))
    assert err <= 1.0, err
    assert moved > 1e-3


@pytest.mark.parametrize("name", ["hex48", "border", "voronoi"])
def test_hessian_vector_product_equals_the_hessian(name):
    """:func:`planar_hessian_vector` is ``H v`` of the assembled exact Hessian, and with the
    shifts of an evolving ``A0`` it is minus the positions block of ``VertexModel.jtimes``."""
    t = tissue(name)
    ref, nb = energies(t, "per-cell")
    A0, P0 = references(t)
    r = perturbed(t)
    st = nb.evaluate(r, A0, P0)
    g = st.geometry
    rng = np.random.default_rng(11)
    v = rng.standard_normal(r.shape)
    V, C = t.n_vertices, t.n_cells
    out, dA, dP = np.empty((V, 2)), np.empty(C), np.empty(C)
    topo = t.topology
    cv = np.ascontiguousarray(topo.corner_vertex, dtype=np.intp)
    offsets = np.ascontiguousarray(topo.cell_offsets, dtype=np.intp)
    hv = kernels.compiled("planar_hessian_vector")

    def product(shift_A):
        return hv(v, cv, offsets, nb.K_A, nb.K_P, nb.line_tension, st.area_residual,
                  st.perimeter_residual, g.unit, g.length, g.grad_area, g.grad_perimeter,
                  shift_A, np.zeros(C), out, dA, dP)

    H = ref.hessian(r, A0, P0)
    assert max_rel(product(np.zeros(C)), (H @ v.ravel()).reshape(V, 2)) <= REL
    assert max_rel(dA, np.add.reduceat(np.einsum("ka,ka->k", g.grad_area, v[cv]),
                                       offsets[:-1])) <= REL
    # the model's exact product, A0 a state (nu_A = 1): rdot block = -(H v - K_A g_A vA0)
    model = VertexModel(t, ref, Protocol(t_final=1.0, nu_A=1.0), A0_init=A0, P0_init=P0)
    y = model.layout.pack(r[t.free], A0, P0)
    w = rng.standard_normal(model.layout.size)
    w[model.layout.positions] = v[t.free].ravel()
    jv = model.jtimes(model.jtimes_setup(0.0, y), w)
    vA0 = np.ascontiguousarray(w[model.layout.A0])
    assert max_rel(-product(vA0)[t.free].ravel(), jv[model.layout.positions]) <= REL


@pytest.mark.parametrize("name", ["hex48", "border", "sphere-cap"])
def test_edge_lengths(name):
    """:func:`edge_lengths` of every corner's edge (vertex to next vertex, through the image
    shift) is the geometry's edge length."""
    t = tissue(name)
    topo = t.topology
    a = np.ascontiguousarray(topo.corner_vertex, dtype=np.intp)
    nxt = topo.corner_next
    b = np.ascontiguousarray(a[nxt])
    off = np.ascontiguousarray(t.corner_offsets[nxt] - t.corner_offsets)
    g = t.space.geometry(t.corner_positions(), topo)
    out = kernels.compiled("edge_lengths")(np.ascontiguousarray(t.vertices), a, b, off,
                                           bool(off.any()), np.empty(len(a)))
    assert max_rel(out, g.length) <= REL


@pytest.mark.parametrize("name", ["hex48", "border", "sphere-cap"])
def test_model_t1_edge_lengths_compiled_equals_numpy(name):
    """``VertexModel.t1_edge_lengths`` (what the T1 events evaluate at every step) is the same
    with ``kernels = "numba"`` (the compiled :func:`edge_lengths`) as with numpy, and both are
    the geometry's lengths of the watched edges (an independent computation: per corner, from
    the corner positions); a pickled model (sweeps ship models to workers) still computes it."""
    t = tissue(name)
    A0, P0 = references(t)
    models = {k: VertexModel(t, VertexEnergy(t, 1.0, 0.8, 0.1, kernels=k),
                             Protocol(t_final=1.0), A0_init=A0, P0_init=P0)
              for k in ("numpy", "numba")}
    r = perturbed(t)
    y = models["numpy"].layout.pack(r[t.free], A0, P0)
    lengths = {k: m.t1_edge_lengths(0.0, y) for k, m in models.items()}
    assert len(lengths["numpy"]) > 0
    assert max_rel(lengths["numba"], lengths["numpy"]) <= REL
    # the geometry's length of each watched edge, found through one of its corners
    topo = t.topology
    g = t.space.geometry(t.corner_positions(models["numpy"].positions(0.0, y)), topo)
    nxt = topo.corner_next
    by_pair = {}
    for k in range(topo.n_corners):
        a, b = int(topo.corner_vertex[k]), int(topo.corner_vertex[nxt[k]])
        by_pair.setdefault((min(a, b), max(a, b)), g.length[k])
    expected = np.array([by_pair[(int(a), int(b))] for a, b in models["numpy"].t1_edges])
    assert max_rel(lengths["numpy"], expected) <= REL
    out = np.empty(len(expected))
    assert pickle.loads(pickle.dumps(models["numba"])).t1_edge_lengths(0.0, y, out) is out
    assert max_rel(out, expected) <= REL


@pytest.mark.parametrize("name", ["hex48", "border", "voronoi"])
def test_model_jtimes_compiled_equals_numpy(name):
    """``VertexModel.jtimes`` with ``kernels = "numba"`` (the compiled product) equals the numpy
    product on the whole state vector, A0 and P0 evolving (nu_A, nu_P) and a pulse active, to
    1e-12 relative; ``with_tissue`` (the model rebuilt after a T1) keeps the kernels."""
    t = tissue(name)
    A0, P0 = references(t)
    protocol = Protocol(t_final=1.0, t_relax=0.0, target_cells=(1,), alpha_P=0.3, nu_A=0.7,
                        nu_P=0.4)
    models = {k: VertexModel(t, VertexEnergy(t, 1.0, 0.8, 0.1, kernels=k), protocol,
                             A0_init=A0, P0_init=P0) for k in ("numpy", "numba")}
    assert models["numba"].energy.kernels == "numba"
    r = perturbed(t)
    products = {}
    for k, m in models.items():
        y = m.layout.pack(r[t.free], A0 * 1.01, P0 * 0.99)
        w = np.random.default_rng(5).standard_normal(m.layout.size)
        products[k] = m.jtimes(m.jtimes_setup(0.5, y), w)
    assert max_rel(products["numba"], products["numpy"]) <= REL
    rebuilt = models["numba"].with_tissue(t)
    assert rebuilt.energy.kernels == "numba"


def test_replaced_moduli_of_a_wrong_shape_are_refused_or_broadcast():
    """The compiled kernels do not check bounds: moduli replaced after construction go through
    ``moduli_arrays`` (a scalar or a non-contiguous array works as in numpy; a wrong shape
    raises ValueError instead of reading past the array's end)."""
    t = tissue("hex48")
    A0, P0 = references(t)
    r = perturbed(t)
    ref = VertexEnergy(t, 1.0, 0.8, 0.1, kernels="numpy").evaluate(r, A0, P0).energy
    e = VertexEnergy(t, 1.0, 0.8, 0.1, kernels="numba")
    e.K_A = 1.0                                                  # a scalar
    e.K_P = np.full(2 * t.n_cells, 0.8)[::2]                     # non-contiguous
    assert e.evaluate(r, A0, P0).energy == pytest.approx(ref, rel=1e-12)
    e.line_tension = np.linspace(0.1, 0.3, t.n_cells)            # per cell, not per corner
    with pytest.raises(ValueError):
        e.evaluate(r, A0, P0)


@pytest.mark.parametrize("name", ["hex48", "voronoi", "border", "short-edge"])
def test_planar_extremes_are_the_geometry_minima(name):
    """``VertexEnergy.extremes`` (the compiled :func:`planar_extremes`): the smallest area and
    edge of the numpy geometry, at the same cell and corner, and the mean |A|; None on the numpy
    path and the sphere."""
    t = tissue(name)
    r = perturbed(t)
    g = t.space.geometry(t.corner_positions(r), t.topology)
    ext = VertexEnergy(t, 1.0, 0.5, 0.1, kernels="numba").extremes(r)
    assert ext[0] == pytest.approx(g.area.min(), rel=REL) and int(ext[1]) == np.argmin(g.area)
    assert ext[2] == pytest.approx(g.length.min(), rel=REL)
    assert int(ext[3]) == np.argmin(g.length)
    assert ext[4] == pytest.approx(np.abs(g.area).mean(), rel=REL)
    assert VertexEnergy(t, 1.0, 0.5, 0.1, kernels="numpy").extremes(r) is None
    cap = tissue("sphere-cap")
    assert VertexEnergy(cap, 1.0, 0.5, 0.1, kernels="numba").extremes(cap.vertices) is None


@pytest.mark.parametrize("damage", ["none", "short", "inverted", "at-threshold",
                                    "just-below-threshold"])
def test_check_state_compiled_equals_numpy(damage):
    """The health check gives the same verdict and message with the compiled pre-check as with
    the numpy geometry: healthy, an edge below min_edge, an inverted cell, and the shortest edge
    exactly at min_edge (healthy) or 1e-13 below it (collapsing): within round-off of the
    threshold the geometry decides."""
    t = tissue("hex48")
    models = {k: VertexModel(t, VertexEnergy(t, 1.0, 0.5, 0.1, kernels=k),
                             Protocol(t_final=1.0)) for k in ("numpy", "numba")}
    m = models["numpy"]
    y = m.initial_state().copy()
    pos = m.layout.free_positions(y)
    topo = t.topology
    a, b = topo.corner_vertex[0], topo.corner_vertex[1]
    min_edge = 1e-6
    if damage == "short":
        pos[b] = pos[a] + t.corner_offsets[0] - t.corner_offsets[1] + 1e-9
    elif damage == "inverted":
        c = topo.corner_cell[0]
        ks = np.flatnonzero(topo.corner_cell == c)
        centre = (t.corner_positions(m.positions(0.0, y))[ks]).mean(axis=0)
        for k in ks:      # mirror the cell's corners through its centre's x: orientation flips
            v = topo.corner_vertex[k]
            pos[v, 0] = 2 * (centre[0] - t.corner_offsets[k, 0]) - pos[v, 0] \
                + 2 * t.corner_offsets[k, 0]
    elif damage.endswith("threshold"):
        min_edge = float(m.geometry(m.positions(0.0, y)).length.min())
        if damage.startswith("just-below"):
            min_edge *= 1 + 1e-13
    msgs = {k: mm.check_state(1.0, y, min_edge) for k, mm in models.items()}
    assert msgs["numba"] == msgs["numpy"]
    assert (msgs["numpy"] is None) == (damage in ("none", "at-threshold"))
    if damage == "inverted":
        assert "inverted" in msgs["numpy"]


def _python(code: str, env: dict, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], env=env, cwd=cwd, capture_output=True,
                          text=True, timeout=120)


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k != KERNELS_ENV}
    env.update(extra)
    return env


def test_without_numba_the_numpy_path_runs_with_one_notice(tmp_path):
    """numba missing (here: made unimportable): the default falls back to numpy, says so once
    (one KernelsWarning for any number of energies), records why, and computes what numpy
    computes; the command line runs the default scene with one warning line and exit 0."""
    code = """
import sys, warnings
sys.modules["numba"] = None                      # import numba raises ImportError
warnings.simplefilter("always")
from vertexpulse import VertexEnergy
from vertexpulse.physics.energy import KernelsWarning
from vertexpulse.tissue import builders
t = builders.flower()
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    ens = [VertexEnergy(t) for _ in range(3)]
kw = [x for x in w if issubclass(x.category, KernelsWarning)]
print(len(kw), ens[0].kernels, ens[0].kernels_requested)
print(ens[0].kernels_note)
print(str(kw[0].message))
"""
    out = _python(code, _env(), tmp_path)
    assert out.returncode == 0, out.stderr
    count, note, message = out.stdout.splitlines()[:3]
    assert count == "1 numpy numba"
    assert "numba" in note and "numpy path runs" in note
    assert "VERTEXPULSE_KERNELS=numpy" in message
    run = """
import sys
sys.modules["numba"] = None
from vertexpulse.cli import main
sys.exit(main(["run", "-o", "out.nc", "--set", "protocol.t_final=6"]))
"""
    out = _python(run, _env(), tmp_path)
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stderr.splitlines() if "compiled kernels" in ln]
    assert len(lines) == 1 and "Traceback" not in out.stderr
    assert (tmp_path / "out.nc").is_file()


def test_read_only_install_caches_in_the_user_folder(tmp_path):
    """Where the package's own folder is not writable (a read-only install; simulated, since
    the tests may run as root, by refusing numba's in-tree cache folder for the copy), numba
    caches the machine code in its per-user folder (``$XDG_CACHE_HOME/numba``), and the next
    process loads it from there instead of compiling."""
    src = Path(kernels.__file__).resolve().parents[2]
    copy = tmp_path / "site"
    shutil.copytree(src / "vertexpulse", copy / "vertexpulse",
                    ignore=shutil.ignore_patterns("__pycache__"))
    code = f"""
import numba.core.caching as caching
real = caching.InTreeCacheLocator.ensure_cache_path
def refuse(self):
    if self.get_cache_path().startswith({str(copy)!r}):
        raise PermissionError("read-only install")
    return real(self)
caching.InTreeCacheLocator.ensure_cache_path = refuse
from vertexpulse.physics import kernels
assert kernels.__file__.startswith({str(copy)!r}), kernels.__file__
f = kernels.compiled("edge_lengths")
import numpy as np
r = np.array([[0.0, 0.0], [3.0, 4.0]])
idx = np.array([0], dtype=np.intp)
print(f(r, idx, np.array([1], dtype=np.intp), np.zeros((0, 2)), False, np.empty(1))[0],
      sum(f.stats.cache_hits.values()), sum(f.stats.cache_misses.values()))
"""
    env = _env(PYTHONPATH=str(copy), XDG_CACHE_HOME=str(tmp_path / "cache"))
    env.pop("NUMBA_CACHE_DIR", None)
    first = _python(code, env, tmp_path)
    assert first.returncode == 0, first.stderr
    assert first.stdout.split() == ["5.0", "0", "1"]                 # compiled, a cache miss
    cached = list((tmp_path / "cache" / "numba").rglob("*.nbi"))
    assert cached, "nothing cached in the per-user folder"
    assert not list((copy / "vertexpulse").rglob("*.nbi"))          # nothing in the install
    second = _python(code, env, tmp_path)
    assert second.returncode == 0, second.stderr
    assert second.stdout.split() == ["5.0", "1", "0"]                # loaded from the cache
