"""Solver bookkeeping that changes no number but is documented, checked against hand counts:

- Euler's energy-guard floor, ``ENERGY_ROUNDOFF`` times ``(1/2) sum (K_A A^2 + K_P P^2)``, on a
  regular hexagon of side 1 (A = 3 sqrt(3)/2, P = 6), and 0 for a model without moduli;
- the SUNDIALS object of a CVODE solver is built once per model and reused by every segment
  of it (a protocol's switch restarts the integration; a new build per segment would cost a
  set-up each), and, with GMRES and difference-quotient products, by the next run of the same
  shape (a sweep's target runs): the same numbers bit for bit as a new build, no object that
  located an event put back, at most ``SPARE_MAX`` kept;
- ``sundials_blas_single_threaded`` returns the number of libraries bundled in scikit-sundae
  that it limited, as threadpoolctl lists them.
"""

from __future__ import annotations

import math
import types

import numpy as np
import pytest

from vertexpulse import Protocol, SolverOptions, VertexEnergy, VertexModel, integrate
from vertexpulse.solve import T1Options
from vertexpulse.solve import solvers
from vertexpulse.solve.solvers import CVODESolver, EulerSolver
from vertexpulse.tissue import hexagon, regular_tissue


def test_energy_guard_floor_is_the_energy_scale_closed_form():
    t = hexagon()
    model = VertexModel(t, VertexEnergy(t, 2.0, 3.0, 0.0), Protocol(t_final=1.0))
    s = EulerSolver(SolverOptions(method="euler", dt=0.01))
    s.model = model
    y = model.initial_state()
    st = model.energy.evaluate(model.positions(0.0, y), np.array([1.0]), np.array([1.0]))
    area, perim = 1.5 * math.sqrt(3.0), 6.0
    assert s._energy_scale(st) == pytest.approx(0.5 * (2.0 * area ** 2 + 3.0 * perim ** 2),
                                                rel=1e-12)
    s.model = types.SimpleNamespace()                   # a model without an energy
    assert s._energy_scale(st) == 0.0


def test_cvode_reuses_its_sundials_object_across_segments(monkeypatch):
    """A step activity at t_relax = 0.3 splits the run into two segments of the same model
    (T1s off, so no swap replaces the model and no event set changes): one build."""
    t = regular_tissue(4, 4, noise=0.0)
    model = VertexModel(t, VertexEnergy(t, 1.0, 1.0, 0.0),
                        Protocol(t_final=1.0, t_relax=0.3, target_cells=(5, 6), alpha_P=0.9))
    builds = []
    real = CVODESolver._build

    def counting(self, m, *args):
        builds.append(m)
        return real(self, m, *args)

    monkeypatch.setattr(CVODESolver, "_build", counting)
    monkeypatch.setattr(solvers, "_SPARE", {})           # no object left by an earlier run
    tr = integrate(model, SolverOptions(method="cvode-bdf"), np.linspace(0, 1.0, 5),
                   t1=T1Options(enabled=False))
    assert tr.success, tr.message
    assert len(builds) == 1


def _perimeter_pair(alpha_P=0.9):
    """Cells 5 and 6 of the 16-cell periodic tissue contract: their shared edge reaches l_T1
    at t = 0.3965 (``test_t1_events.py``)."""
    t = regular_tissue(4, 4, noise=0.0)
    return VertexModel(t, VertexEnergy(t, 1.0, 1.0, 0.0),
                       Protocol(t_final=1.0, t_relax=0.0, target_cells=(5, 6), alpha_P=alpha_P))


def _same(a, b):
    assert a.status == b.status and a.message == b.message
    assert a.counters == b.counters
    np.testing.assert_array_equal(a.times, b.times)
    np.testing.assert_array_equal(a.states, b.states)
    assert [(e.time, e.vertices) for e in a.t1_events] == [(e.time, e.vertices)
                                                             for e in b.t1_events]


def test_cvode_reuses_its_sundials_object_across_runs(monkeypatch):
    """Runs of the same shape take the object the previous one put back (no build) and step
    exactly as on a new one; a run that located a T1 event does not put its object back (it
    keeps the event); a sparse build is never put back (its pattern is the model's)."""
    builds = []
    real = CVODESolver._build

    def counting(self, m, *args):
        builds.append(m)
        return real(self, m, *args)

    monkeypatch.setattr(CVODESolver, "_build", counting)
    opt = SolverOptions(method="cvode-bdf", rtol=1e-8, atol=1e-8)
    outs = np.linspace(0.0, 1.0, 11)
    calm = _perimeter_pair(alpha_P=0.2)                  # no T1
    fresh = {}
    monkeypatch.setattr(solvers, "SPARE_MAX", 0)         # nothing kept: a new build each
    for name, m in (("calm", calm), ("t1", _perimeter_pair())):
        fresh[name] = integrate(m, opt, outs)
    assert len(fresh["calm"].t1_events) == 0 and len(fresh["t1"].t1_events) == 1
    monkeypatch.setattr(solvers, "SPARE_MAX", 8)
    monkeypatch.setattr(solvers, "_SPARE", {})
    builds.clear()
    first = integrate(calm, opt, outs)
    assert len(builds) == 1 and sum(map(len, solvers._SPARE.values())) == 1
    again = integrate(_perimeter_pair(alpha_P=0.2), opt, outs)   # another model, same shape
    assert len(builds) == 1
    _same(first, fresh["calm"])
    _same(again, fresh["calm"])
    # the T1 run takes the spare, locates its event on it (not put back), builds for the new
    # topology and puts that one back
    t1 = integrate(_perimeter_pair(), opt, outs)
    _same(t1, fresh["t1"])
    assert len(builds) == 2 and sum(map(len, solvers._SPARE.values())) == 1
    monkeypatch.setattr(solvers, "_SPARE", {})
    integrate(calm, SolverOptions(method="cvode-bdf", linear_solver="sparse"), outs)
    assert solvers._SPARE == {}


def test_spare_objects_are_bounded(monkeypatch):
    """At most ``SPARE_MAX`` objects are kept, the oldest shapes dropped first."""
    monkeypatch.setattr(solvers, "_SPARE", {})
    monkeypatch.setattr(solvers, "SPARE_MAX", 2)
    m = _perimeter_pair(alpha_P=0.2)
    for rtol in (1e-6, 1e-7, 1e-8):
        integrate(m, SolverOptions(method="cvode-bdf", rtol=rtol), [0.5, 1.0],
                  t1=T1Options(enabled=False))
    kept = [key[1].rtol for key in solvers._SPARE]
    assert kept == [1e-7, 1e-8] and all(len(v) == 1 for v in solvers._SPARE.values())


def test_the_thread_limiter_counts_the_libraries_it_limited():
    threadpoolctl = pytest.importorskip("threadpoolctl")
    from vertexpulse.solve.solvers import sundials_blas_single_threaded
    sundials_blas_single_threaded.cache_clear()
    n = sundials_blas_single_threaded()
    bundled = [lib for lib in threadpoolctl.ThreadpoolController().lib_controllers
               if lib.user_api in ("blas", "openmp") and "scikit_sundae" in str(lib.filepath)]
    assert n == len(bundled)


def test_a_fresh_edge_across_the_periodic_seam_is_measured_across_it():
    """The T1 book forgets a fresh edge once it is longer than l_new, measuring it as the model
    does (across the periodic seam, with the corner shift), not as the raw distance between its
    two vertices: on the 16-cell periodic tissue an edge across the seam is ~1 long while its
    vertices' raw distance is ~the box; with l_new = 1.5 (longer than every edge) it stays
    fresh, with l_new = 0.5 it is forgotten."""
    from vertexpulse.solve.driver import _T1Book
    t = regular_tissue(4, 4, noise=0.0)
    model = VertexModel(t, VertexEnergy(t, 1.0, 1.0, 0.0), Protocol(t_final=1.0))
    y = model.initial_state()
    r = model.positions(0.0, y)
    edges = model.t1_edges
    lengths = model.t1_edge_lengths(0.0, y)
    raw = np.linalg.norm(r[edges[:, 1]] - r[edges[:, 0]], axis=1)
    seam = int(np.argmax(raw - lengths))
    assert raw[seam] > 2.0 and lengths[seam] == pytest.approx(1.0, rel=1e-12)
    a, b = (int(v) for v in edges[seam])
    for l_new, kept in [(1.5, True), (0.5, False)]:
        book = _T1Book(T1Options(threshold=0.01, new_length=l_new), 1.0)
        book.fresh[(b, a)] = frozenset()                 # either orientation is found
        book.grow(model, 0.0, y)
        assert ((b, a) in book.fresh) == kept


def test_integrate_prints_nothing_unless_asked(capfd):
    """``progress`` is off by default: a library call writes nothing to stdout or stderr
    (with ``progress=True`` it reports on stderr)."""
    t = regular_tissue(4, 4, noise=0.0)
    model = VertexModel(t, VertexEnergy(t, 1.0, 1.0, 0.0),
                        Protocol(t_final=0.5, t_relax=0.0, target_cells=(5,), alpha_P=0.3))
    tr = integrate(model, SolverOptions(), [0.25, 0.5])
    assert tr.success
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    integrate(model, SolverOptions(), [0.25, 0.5], progress=True)
    assert capfd.readouterr().err != ""


def test_exact_products_are_at_the_state_cvode_asks_for():
    """CVODE's exact Jacobian products (``jtimes = "exact"``) reuse the last right-hand side's
    energy state only when it was at the state of the set-up call: with the solver's last
    state left at the initial tissue and the set-up asked at another state, J v must be the
    central difference of the right-hand side at that other state, not at the first."""
    t = regular_tissue(4, 4, noise=0.1, seed=3)
    model = VertexModel(t, VertexEnergy(t, 1.0, 1.0, 0.05), Protocol(t_final=1.0))
    s = CVODESolver(SolverOptions(method="cvode-bdf", jtimes="exact"))
    s.model, s.seg = model, model.switches(0.0, 1.0)
    y0 = model.initial_state()
    rng = np.random.default_rng(0)
    y1 = y0 + 0.05 * rng.standard_normal(y0.size) * (np.arange(y0.size) < 2 * t.vertices.shape[0])
    # the solver's last right-hand side: at y0 (as after a step there)
    s._last = (0.0, y0.copy(), model.evaluate(0.0, y0, s.seg, np.empty(y0.size)))

    def guard(work, out):
        work(out)

    jt = s._jactimes(model, guard)
    jt.setupfn(0.0, y1, None)
    v = rng.standard_normal(y0.size)
    jv = np.empty(y0.size)
    jt.solvefn(0.0, y1, None, v, jv)
    h = 1e-6
    fd = (model.rhs(0.0, y1 + h * v) - model.rhs(0.0, y1 - h * v)) / (2 * h)
    np.testing.assert_allclose(jv, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
