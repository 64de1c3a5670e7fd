"""Numbers from vertexpulse.physics.energy: the gradient and the sparse Hessian against central
finite
differences, and the invariants of the energy (zero net force, translation, rotation, box-vector
shifts, each edge's line tension counted once)."""

from __future__ import annotations

import numpy as np
import pytest

from vertexpulse import Protocol, VertexModel
from vertexpulse.tissue import builders
from vertexpulse.physics import VertexEnergy
from vertexpulse.space import polygon_geometry
from vertexpulse.space import Plane
from vertexpulse.physics import CSCAssembler
from vertexpulse.tissue import Tissue
from vertexpulse.mesh import Topology

# the oracle checks on both kernels: compiled (the default) and numpy (tests/conftest.py)
pytestmark = pytest.mark.usefixtures("each_kernels")

SQRT3 = np.sqrt(3.0)
TISSUES = ["regular", "voronoi", "flower"]


# -- tissues and energies -------------------------------------------------------------------------
def flower(noise: float = 0.05, seed: int = 5) -> Tissue:
    """Seven noisy pointy-top hexagons (a centre and its ring) on the open plane."""
    return builders.flower(noise, seed)


@pytest.fixture(scope="module")
def tissues():
    return {"regular": builders.regular_tissue(6, 8, seed=1),
            "voronoi": builders.voronoi_tissue(48, seed=1),
            "flower": flower()}


def references(tissue):
    """A0, P0 = 0.9 x the initial areas, 1.1 x the initial perimeters (every term non-zero)."""
    g = polygon_geometry(tissue.corner_positions(), tissue.topology)
    return 0.9 * g.area, 1.1 * g.perimeter


def make_energy(tissue, moduli: str, J: float = 0.3) -> VertexEnergy:
    if moduli == "scalar":
        return VertexEnergy(tissue, K_A=1.0, K_P=0.5, J=J)
    rng = np.random.default_rng(7)
    C = tissue.n_cells
    return VertexEnergy(tissue, K_A=rng.uniform(0.5, 2.0, C), K_P=rng.uniform(0.1, 1.0, C), J=J)


def max_rel(a, b) -> float:
    """``max |a - b| / max |b|``."""
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(b).max())


def perturbed(tissue, seed=3, size=0.03):
    rng = np.random.default_rng(seed)
    return tissue.vertices + size * rng.standard_normal(tissue.vertices.shape)


# -- finite differences ---------------------------------------------------------------------------
@pytest.mark.parametrize("moduli", ["scalar", "per-cell"])
@pytest.mark.parametrize("name", TISSUES)
def test_gradient_against_finite_differences(tissues, name, moduli):
    t = tissues[name]
    en = make_energy(t, moduli)
    A0, P0 = references(t)
    r = perturbed(t)
    st = en.evaluate(r, A0, P0)
    h = 1e-5
    fd = np.empty(r.size)
    flat = r.ravel()
    for i in range(r.size):
        rp, rm = flat.copy(), flat.copy()
        rp[i] += h
        rm[i] -= h
        fd[i] = (en.energy(rp.reshape(r.shape), A0, P0)
                 - en.energy(rm.reshape(r.shape), A0, P0)) / (2 * h)
    assert max_rel(st.gradient.ravel(), fd) < 1e-6
    # the gradient-only entry point against the same finite differences (not against
    # evaluate(), which it calls)
    assert max_rel(en.gradient(r, A0, P0).ravel(), fd) < 1e-6


@pytest.mark.parametrize("moduli", ["scalar", "per-cell"])
@pytest.mark.parametrize("name", TISSUES)
def test_hessian_against_finite_differences(tissues, name, moduli):
    t = tissues[name]
    en = make_energy(t, moduli)
    A0, P0 = references(t)
    r = perturbed(t)
    hess = en.hessian(r, A0, P0).toarray()
    n = r.size
    assert hess.shape == (n, n)
    h = 1e-5
    fd = np.empty((n, n))
    flat = r.ravel()
    for i in range(n):
        rp, rm = flat.copy(), flat.copy()
        rp[i] += h
        rm[i] -= h
        fd[:, i] = (en.gradient(rp.reshape(r.shape), A0, P0)
                    - en.gradient(rm.reshape(r.shape), A0, P0)).ravel() / (2 * h)
    assert max_rel(hess, fd) < 1e-6
    assert np.abs(hess - hess.T).max() < 1e-12 * np.abs(hess).max()


@pytest.mark.parametrize("name", TISSUES)
def test_hessian_values_match_their_positions(tissues, name):
    """The values and positions pair up: summing them by hand gives the same matrix."""
    t = tissues[name]
    en = make_energy(t, "per-cell")
    A0, P0 = references(t)
    r = perturbed(t)
    st = en.evaluate(r, A0, P0)
    vals = en.hessian_values(st)
    rows, cols = en.hessian_positions()
    assert vals.shape == rows.shape == cols.shape
    n = r.size
    dense = np.zeros((n, n))
    np.add.at(dense, (rows, cols), vals)
    asm = CSCAssembler(rows, cols, (n, n))
    np.testing.assert_allclose(asm.matrix(vals).toarray(), dense, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(en.hessian(r, A0, P0).toarray(), dense, rtol=1e-13, atol=1e-13)
    out = np.empty(asm.nnz)
    assert asm.data(vals, out) is out
    np.testing.assert_array_equal(out, asm.data(vals))


def test_energy_state_is_consistent(tissues):
    t = tissues["voronoi"]
    en = make_energy(t, "per-cell")
    A0, P0 = references(t)
    r = perturbed(t)
    st = en.evaluate(r, A0, P0)
    g = polygon_geometry(t.corner_positions(r), t.topology)
    for field in ("edge", "length", "unit", "area", "perimeter", "grad_area", "grad_perimeter"):
        np.testing.assert_allclose(getattr(st.geometry, field), getattr(g, field), rtol=1e-13,
                                   atol=1e-14, err_msg=field)
    np.testing.assert_allclose(st.area_residual, g.area - A0, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(st.perimeter_residual, g.perimeter - P0, rtol=1e-13, atol=1e-14)
    topo = t.topology
    V = topo.n_vertices
    grad = np.stack([np.bincount(topo.corner_vertex, st.corner_gradient[:, a], minlength=V)
                     for a in range(2)], axis=1)
    np.testing.assert_allclose(st.gradient, grad, rtol=1e-13, atol=1e-14)
    lam = en.J / topo.edges.corner_multiplicity
    e = (0.5 * (en.K_A @ (g.area - A0) ** 2 + en.K_P @ (g.perimeter - P0) ** 2)
         + lam @ g.length)
    assert st.energy == pytest.approx(e, rel=1e-13)
    # a second evaluation leaves the first state untouched
    saved = {f: getattr(st.geometry, f).copy() for f in ("edge", "length", "area", "grad_area")}
    grad0 = st.gradient.copy()
    en.evaluate(r + 0.1, A0, P0)
    for f, v in saved.items():
        np.testing.assert_array_equal(getattr(st.geometry, f), v)
    np.testing.assert_array_equal(st.gradient, grad0)


# -- invariants -----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", TISSUES)
def test_forces_sum_to_zero(tissues, name):
    t = tissues[name]
    en = make_energy(t, "per-cell")
    A0, P0 = references(t)
    g = en.gradient(perturbed(t), A0, P0)
    assert np.abs(g.sum(axis=0)).max() < 1e-12 * np.abs(g).sum()


@pytest.mark.parametrize("name", TISSUES)
def test_energy_is_invariant_under_translation(tissues, name):
    t = tissues[name]
    en = make_energy(t, "per-cell")
    A0, P0 = references(t)
    r = perturbed(t)
    st = en.evaluate(r, A0, P0)
    for shift in ([0.37, -1.21], [250.0, 31.0]):
        moved = en.evaluate(r + np.asarray(shift), A0, P0)
        assert moved.energy == pytest.approx(st.energy, rel=1e-12)
        np.testing.assert_allclose(moved.geometry.area, st.geometry.area, rtol=1e-12)
        assert max_rel(moved.gradient, st.gradient) < 1e-10


def test_energy_is_invariant_under_rotation_on_the_plane(tissues):
    t = tissues["flower"]
    en = make_energy(t, "per-cell")
    A0, P0 = references(t)
    r = perturbed(t)
    st = en.evaluate(r, A0, P0)
    c, s = np.cos(0.7), np.sin(0.7)
    rot = np.array([[c, -s], [s, c]])
    turned = en.evaluate((r - [0.3, 0.2]) @ rot.T, A0, P0)
    assert turned.energy == pytest.approx(st.energy, rel=1e-12)
    np.testing.assert_allclose(turned.geometry.perimeter, st.geometry.perimeter, rtol=1e-12)
    assert max_rel(turned.gradient, st.gradient @ rot.T) < 1e-12
    h0 = en.hessian(r, A0, P0).toarray()
    h1 = en.hessian((r - [0.3, 0.2]) @ rot.T, A0, P0).toarray()
    big = np.kron(np.eye(t.n_vertices), rot)
    assert max_rel(h1, big @ h0 @ big.T) < 1e-12


@pytest.mark.parametrize("name", ["regular", "voronoi"])
@pytest.mark.parametrize("vertex", [0, 17])
def test_box_vector_shift_of_one_vertex_changes_nothing(tissues, name, vertex):
    t = tissues[name]
    A0, P0 = references(t)
    r = perturbed(t)
    topo = t.topology
    lx, ly = t.space.lengths
    for dx, dy in [(1, 0), (0, -1), (2, 1)]:
        r2 = r.copy()
        r2[vertex] += [dx * lx, dy * ly]
        shift = topo.corner_shift.copy()
        shift[topo.corner_vertex == vertex] -= [dx, dy]
        topo2 = Topology(topo.n_vertices, topo.cell_offsets, topo.corner_vertex, shift)
        t2 = Tissue(topo2, r2, t.space)
        np.testing.assert_allclose(t2.corner_positions(), t.corner_positions(r), rtol=0,
                                   atol=1e-12)
        e1 = make_energy(t, "per-cell")
        e2 = make_energy(t2, "per-cell")
        s1, s2 = e1.evaluate(r, A0, P0), e2.evaluate(r2, A0, P0)
        assert abs(s2.energy - s1.energy) < 1e-12 * max(1.0, abs(s1.energy))
        np.testing.assert_allclose(s2.geometry.area, s1.geometry.area, rtol=0, atol=1e-12)
        np.testing.assert_allclose(s2.geometry.perimeter, s1.geometry.perimeter, rtol=0,
                                   atol=1e-12)
        np.testing.assert_allclose(s2.gradient, s1.gradient, rtol=0, atol=1e-12)
        h1 = e1.hessian(r, A0, P0)
        h2 = e2.hessian(r2, A0, P0)
        assert abs(h1 - h2).max() < 1e-11


@pytest.mark.parametrize("name", TISSUES)
def test_line_tension_counts_each_edge_once(tissues, name):
    t = tissues[name]
    A0, P0 = references(t)
    r = perturbed(t)
    edges = t.topology.edges
    box = t.box if t.box is not None else np.zeros(2)
    vec = r[edges.vertices[:, 1]] + edges.shift * box - r[edges.vertices[:, 0]]
    total = np.hypot(vec[:, 0], vec[:, 1]).sum()
    J = 0.37
    e0 = make_energy(t, "per-cell", J=0.0).energy(r, A0, P0)
    e1 = make_energy(t, "per-cell", J=J).energy(r, A0, P0)
    assert e1 - e0 == pytest.approx(J * total, rel=1e-12)
    if t.space.periodic:                    # closed tissue: J sum_edges l = (J / 2) sum_c P_c
        per = polygon_geometry(t.corner_positions(r), t.topology).perimeter.sum()
        assert J * total == pytest.approx(0.5 * J * per, rel=1e-13)
    else:                                   # open patch: border edges belong to one cell
        assert edges.is_border.any()


def test_single_hexagon_energy_closed_form():
    t = builders.hexagon(1.3)
    en = VertexEnergy(t, K_A=2.0, K_P=0.7, J=0.4)
    A, P = 1.5 * SQRT3 * 1.3 ** 2, 6 * 1.3
    st = en.evaluate(np.array(t.vertices), np.array([0.8 * A]), np.array([1.2 * P]))
    expect = 0.5 * 2.0 * (0.2 * A) ** 2 + 0.5 * 0.7 * (0.2 * P) ** 2 + 0.4 * P
    assert st.energy == pytest.approx(expect, rel=1e-14)
    # radial forces of equal size: dE/dr_v = (K_A dA (sqrt3/2) a + K_P dP + J) * radial unit
    radial = t.vertices / 1.3
    mag = 2.0 * 0.2 * A * 0.5 * SQRT3 * 1.3 - 0.7 * 0.2 * P + 0.4
    np.testing.assert_allclose(st.gradient, mag * radial, atol=1e-13)


# -- the Jacobian of the model with prescribed vertices -------------------------------------------
def test_model_jacobian_with_prescribed_border_against_finite_differences(tissues):
    t0 = tissues["flower"]
    border = np.flatnonzero(t0.topology.vertex_valence < 3)
    t = Tissue(t0.topology, t0.vertices, Plane(), prescribed=border)
    pr = Protocol(t_final=2.0, t_relax=0.0, nu_A=0.7, nu_P=0.4)
    en = make_energy(t, "per-cell")
    A0, P0 = references(t)
    m = VertexModel(t, en, pr, A0_init=A0, P0_init=P0)
    _, y = m.segment(0.0, 1.0, m.initial_state())
    y = y + 0.02 * np.random.default_rng(2).standard_normal(y.size)
    jac = m.jacobian_matrix(0.5, y).toarray()
    h = 1e-6
    fd = np.empty_like(jac)
    for i in range(y.size):
        yp, ym = y.copy(), y.copy()
        yp[i] += h
        ym[i] -= h
        fd[:, i] = (m.rhs(0.5, yp) - m.rhs(0.5, ym)) / (2 * h)
    assert max_rel(jac, fd) < 1e-6
    np.testing.assert_array_equal(m.jacobian(0.5, y), m.jacobian_matrix(0.5, y).data)


# -- chunked evaluation ---------------------------------------------------------------------------
def house() -> Tissue:
    """A square with a triangle on top (cells of 3 and 4 corners) on the open plane."""
    return Tissue.from_cells([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 1.7]],
                             [[0, 1, 2, 3], [3, 2, 4]])


def fresh_topology(tissue) -> Tissue:
    """The same tissue on a new topology object (so that it gets a new plan)."""
    t = tissue.topology
    topo = Topology(t.n_vertices, t.cell_offsets, t.corner_vertex, t.corner_shift)
    return Tissue(topo, tissue.vertices, tissue.space, tissue.prescribed)


@pytest.mark.parametrize("chunk", [1, 3, 20])
@pytest.mark.parametrize("name", TISSUES + ["house"])
def test_small_chunks_give_the_same_numbers(tissues, name, chunk, monkeypatch):
    """The hot paths work chunk by chunk of whole cells; any chunking gives the same result."""
    from vertexpulse.space import polygon as geometry

    t = house() if name == "house" else tissues[name]
    A0, P0 = references(t)
    r = perturbed(t)
    ref = make_energy(t, "per-cell")
    monkeypatch.setattr(geometry, "CHUNK_CORNERS", chunk)
    t2 = fresh_topology(t)
    en = make_energy(t2, "per-cell")
    if t.topology.n_corners > chunk:
        assert len(geometry.corner_plan(t2.topology).chunks) > 1
    s1, s2 = ref.evaluate(r, A0, P0), en.evaluate(r, A0, P0)
    assert s2.energy == pytest.approx(s1.energy, rel=1e-14)
    for f in ("edge", "length", "unit", "area", "perimeter", "grad_area", "grad_perimeter"):
        np.testing.assert_allclose(getattr(s2.geometry, f), getattr(s1.geometry, f), rtol=1e-14,
                                   atol=1e-15, err_msg=f)
    np.testing.assert_allclose(s2.corner_gradient, s1.corner_gradient, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(s2.gradient, s1.gradient, rtol=1e-13, atol=1e-14)
    h1, h2 = ref.hessian(r, A0, P0), en.hessian(r, A0, P0)
    assert abs(h1 - h2).max() < 1e-13 * abs(h1).max()
    g2 = geometry.polygon_geometry(t2.corner_positions(r), t2.topology)
    np.testing.assert_allclose(g2.area, s1.geometry.area, rtol=1e-14)


@pytest.mark.parametrize("moduli", ["scalar", "per-cell"])
def test_triangle_and_square_hessian_against_finite_differences(moduli):
    t = house()
    en = make_energy(t, moduli)
    A0, P0 = references(t)
    r = perturbed(t, size=0.05)
    hess = en.hessian(r, A0, P0).toarray()
    h = 1e-5
    fd = np.empty_like(hess)
    flat = r.ravel()
    for i in range(r.size):
        rp, rm = flat.copy(), flat.copy()
        rp[i] += h
        rm[i] -= h
        fd[:, i] = (en.gradient(rp.reshape(r.shape), A0, P0)
                    - en.gradient(rm.reshape(r.shape), A0, P0)).ravel() / (2 * h)
    assert max_rel(hess, fd) < 1e-6
    g = np.array([(en.energy((flat + h * np.eye(r.size)[i]).reshape(r.shape), A0, P0)
                   - en.energy((flat - h * np.eye(r.size)[i]).reshape(r.shape), A0, P0))
                  / (2 * h) for i in range(r.size)])
    assert max_rel(en.gradient(r, A0, P0).ravel(), g) < 1e-6


def test_csc_assembler_sums_drops_and_never_shares_its_result():
    rng = np.random.default_rng(4)
    rows = rng.integers(-1, 6, 200)
    cols = rng.integers(-1, 5, 200)
    vals = rng.standard_normal(200)
    asm = CSCAssembler(rows, cols, (6, 5))
    keep = (rows >= 0) & (cols >= 0)
    dense = np.zeros((6, 5))
    np.add.at(dense, (rows[keep], cols[keep]), vals[keep])
    np.testing.assert_allclose(asm.matrix(vals).toarray(), dense, rtol=1e-14, atol=1e-14)
    first = asm.data(vals)
    kept = first.copy()
    out = np.full(asm.nnz, np.nan)
    assert asm.data(2 * vals, out) is out
    np.testing.assert_allclose(out, 2 * kept, rtol=1e-14, atol=1e-14)
    again = asm.data(3 * vals)
    np.testing.assert_array_equal(first, kept)               # the first result is untouched
    np.testing.assert_allclose(again, 3 * kept, rtol=1e-14, atol=1e-14)
    # the same sums as numpy.bincount, bit for bit
    ref = np.bincount(asm.slot, weights=vals, minlength=asm.nnz + 1)[: asm.nnz]
    np.testing.assert_array_equal(asm.data(vals), ref)
    with pytest.raises(ValueError):
        asm.data(vals[:-1])


def test_hessian_values_into_a_slice_and_scaled(tissues):
    t = tissues["voronoi"]
    en = make_energy(t, "per-cell")
    A0, P0 = references(t)
    st = en.evaluate(perturbed(t), A0, P0)
    ref = en.hessian_values(st).copy()
    big = np.full(len(ref) + 5, 7.0)
    got = en.hessian_values(st, out=big[2:-3], scale=-2.0)
    assert np.shares_memory(got, big)
    np.testing.assert_allclose(big[2:-3], -2.0 * ref, rtol=1e-14, atol=1e-14)
    assert (big[:2] == 7.0).all() and (big[-3:] == 7.0).all()
    with pytest.raises(ValueError):
        en.hessian_values(st, out=np.empty(len(ref) - 1))


def test_energy_survives_pickling(tissues):
    import pickle

    t = tissues["regular"]
    en = make_energy(t, "per-cell")
    A0, P0 = references(t)
    r = perturbed(t)
    st = en.evaluate(r, A0, P0)
    en.hessian(r, A0, P0)
    copy = pickle.loads(pickle.dumps(en))
    st2 = copy.evaluate(r, A0, P0)
    assert st2.energy == st.energy
    np.testing.assert_array_equal(st2.gradient, st.gradient)
    assert abs(copy.hessian(r, A0, P0) - en.hessian(r, A0, P0)).max() == 0.0
