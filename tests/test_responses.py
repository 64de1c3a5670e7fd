"""Responses of many targets from one relaxed tissue equal separate full runs."""

import numpy as np

from vertexpulse import Protocol, SolverOptions, VertexEnergy, VertexModel, integrate
from vertexpulse.analysis import response
from vertexpulse.tissue import regular_tissue
from vertexpulse.paper import ResponseSetup, choose_targets, degeneracy, target_responses

OPT = SolverOptions(method="cvode-bdf", linear_solver="gmres", preconditioner="none",
                    rtol=1e-9, atol=1e-10)


def test_shared_relaxation_matches_full_runs():
    tissue = regular_tissue(6, 8, seed=4)
    setup = ResponseSetup(t_relax=1.0, t_final=2.0, output_dt=0.25, cases=("none", "nu_A"),
                          options=OPT)
    targets = choose_targets(tissue.n_cells, 3, seed=2)
    assert len(set(targets)) == 3 and np.array_equal(targets, choose_targets(48, 3, 2))
    ds = target_responses(tissue, 1.0, 0.6, 0.1, targets, setup)
    assert (ds.status.values == "success").all()
    assert ds.R.sizes == {"case": 2, "activity": 2, "target": 3, "time": 5}
    assert np.allclose(ds.R.isel(time=0), 0.0) and np.allclose(ds.Q.isel(time=0), 0.0)
    energy = VertexEnergy(tissue, 1.0, 0.6, 0.1)
    for ic, nu_a in enumerate((0.0, 1.0)):
        for ia, key in enumerate(("alpha_A", "alpha_P")):
            c = int(targets[1])
            m = VertexModel(tissue, energy, Protocol(t_final=2.0, t_relax=1.0, target_cells=(c,),
                                                     nu_A=nu_a, **{key: 0.5}))
            full = response(integrate(m, OPT, np.linspace(0, 2, 9)).to_xarray(), t_relax=1.0)
            np.testing.assert_allclose(ds.R.values[ic, ia, 1], full.R.values[4:, c], atol=1e-7)
            np.testing.assert_allclose(ds.Q.values[ic, ia, 1], full.Q.values[4:, c], atol=1e-7)


def test_failures_are_kept_and_marked():
    tissue = regular_tissue(6, 8, seed=4)
    setup = ResponseSetup(t_relax=0.5, t_final=1.5, output_dt=0.25, activities=("perimeter",),
                          options=SolverOptions(method="euler", dt=0.01, max_steps=80))
    ds = target_responses(tissue, 1.0, 0.6, 0.1, [5], setup)
    assert ds.status.values.ravel().tolist() == ["failed"]
    assert "too much work" in str(ds.message.values.ravel()[0])
    R = ds.R.values.ravel()
    assert np.isfinite(R[:4]).all() and np.isnan(R[4:]).all()   # 80 steps: kept to t = 1.25


def test_zero_line_tension_is_flagged_degenerate():
    tissue = regular_tissue(6, 8, seed=4)
    assert degeneracy(tissue, VertexEnergy(tissue, 1.0, 0.5, 0.0)) != ""
    assert degeneracy(tissue, VertexEnergy(tissue, 1.0, 0.5, 0.1)) == ""


def test_summarise_fits_every_target_as_exponential_fit_does(run48):
    """summarise's batched relaxation times: the same accepted fits as exponential_fit one
    series at a time, tau to 1e-6; a run that stopped early is counted failed and not fitted."""
    import xarray as xr

    from vertexpulse.analysis import exponential_fit
    from vertexpulse.paper.responses import summarise

    resp = response(run48).sel(time=slice(5.0, None))
    R, Q = resp.R.values.T.copy(), resp.Q.values.T.copy()      # (target = cell, time)
    status = np.full(R.shape[0], "success", dtype=object)
    R[7, 30:] = Q[7, 30:] = np.nan
    status[7] = "failed"
    ds = xr.Dataset({"R": (("target", "time"), R), "Q": (("target", "time"), Q),
                     "status": ("target", status.astype(str))},
                    coords={"time": resp.time.values, "target": np.arange(R.shape[0])})
    out = summarise(ds)
    t = resp.time.values
    for name, x in (("R", R), ("Q", Q)):
        one = [exponential_fit(t, row, fit_offset=False) if np.isfinite(row).all() else None
               for row in x]
        ok = np.array([f is not None and f["success"] for f in one])
        assert 10 < ok.sum() < len(one)
        np.testing.assert_array_equal(out[f"fit_{name}_ok"].values, ok)
        np.testing.assert_allclose(out[f"tau_{name}"].values[ok],
                                   [f["tau"] for f, k in zip(one, ok) if k], rtol=1e-6)
        assert np.isnan(out[f"tau_{name}"].values[~ok]).all()
    assert int(out.n_failed) == 1 and int(out.n_ok) == R.shape[0] - 1


def test_the_target_is_measured_on_its_outline_in_force_after_a_t1():
    """Cells 5 and 6 of the noise-free 16-cell patch contract their perimeters and lose their
    shared junction at t = 0.3965 (tests/test_t1_events.py): after it, cell 5's R is that of
    its new outline (one corner fewer), here compared with the space's own area of the cell in
    the topology in force at each output; the outline the run started with gives another
    number."""
    from vertexpulse.paper.responses import _series

    t = regular_tissue(4, 4, noise=0.0)
    pr = Protocol(t_final=1.0, t_relax=0.0, target_cells=(5, 6), alpha_P=0.9)
    m = VertexModel(t, VertexEnergy(t, 1.0, 1.0, 0.0), pr)
    times = np.linspace(0.0, 1.0, 11)
    tr = integrate(m, SolverOptions(method="cvode-bdf", linear_solver="sparse"), times)
    assert tr.success and len(tr.t1_events) == 1 and 5 in tr.t1_events[0].cells[:2]
    R, _ = _series(tr, 5, times)
    area = np.array([tr.topologies[i][1].geometry(
        tr.topologies[i][1].positions(tt, y)).area[5]
        for tt, y, i in zip(tr.times, tr.states, tr.time_topology)])
    np.testing.assert_allclose(R, (area[0] - area) / area[0], rtol=1e-12, atol=1e-14)
    assert tr.time_topology[-1] == 1
    old = m.geometry(m.positions(1.0, tr.states[-1])).area[5]      # the starting outline
    assert abs((area[0] - old) / area[0] - R[-1]) > 1e-3

