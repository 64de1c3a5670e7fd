"""Tracked tissues on the plane, with a topology per frame: the format's round trip, the planar
replay against an independent Euler loop, and the T1s of the data through the replay.

The independent reference (:func:`euler_reference`) is written here from the paper's equations
only (shoelace area, straight perimeter, E = K_A/2 (A - A0)^2 + K_P/2 (P - P0)^2, dr/dt = -dE/dr,
dA0/dt = -nu_A (A0 - A) + m_A A0(0), dP0/dt = f_P(t) with the sine pulse of Eqs. 6-7 written out
by hand); it imports nothing from vertexpulse but the tracked tissue it reads.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from vertexpulse.errors import ReplayError, TissueError
from vertexpulse.paper import PAPER_PARAMETERS, build_replay, replay, replay_options
from vertexpulse.paper.tracks import PULSE_DTYPE
from vertexpulse.solve import T1Options
from vertexpulse.tracking.format import read_tracks, write_tracks
from vertexpulse.tracking.tissue import (
    DATA_T1_DTYPE,
    polygon_areas_perimeters,
    validate_tracks,
)


def hex_patch(rings=2):
    """Pointy-top hexagons of side 1 within ``rings`` of the centre: positions (V, 2), cycles
    (counter-clockwise), and which cells are on the outer ring."""
    centres, ring = [], []
    for q in range(-rings, rings + 1):
        for r in range(-rings, rings + 1):
            s = -q - r
            if max(abs(q), abs(r), abs(s)) <= rings:
                centres.append((np.sqrt(3) * (q + r / 2), 1.5 * r))
                ring.append(max(abs(q), abs(r), abs(s)))
    angles = np.pi / 6 + np.arange(6) * np.pi / 3
    corners = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    verts, cells = [], []
    for c in centres:
        cyc = []
        for p in np.asarray(c) + corners:
            for i, v in enumerate(verts):
                if np.hypot(*(v - p)) < 1e-6:
                    cyc.append(i)
                    break
            else:
                verts.append(p)
                cyc.append(len(verts) - 1)
        cells.append(cyc)
    return np.array(verts), cells, np.array(ring) == rings


def planar_tracks(n_frames=5, dt=0.25, rate=0.05):
    """The hexagon patch with its outer ring prescribed, spreading from the origin."""
    x0, cells, outer = hex_patch()
    times = dt * np.arange(n_frames)
    pos = np.stack([x0 * (1 + rate * t) for t in times])
    border = np.flatnonzero(outer)
    prescribed = np.unique(np.concatenate([cells[c] for c in border]))
    areas, perims = polygon_areas_perimeters(pos, cells)
    pulses = np.zeros(1, dtype=PULSE_DTYPE)
    pulses[0] = (0, 0.1, 0.6, True, 0.4, 0.5)  # the centre cell (id 0 is not the centre)
    centre = int(np.argmin([np.hypot(*x0[c].mean(axis=0)) for c in cells]))
    pulses["cell"] = centre
    return validate_tracks(times, pos, cells, prescribed, border_cells=border, areas=areas,
                           perimeters=perims, pulses={"perimeter": pulses}, space="plane",
                           source="test patch")


# ------------------------------------------------------------------------- the reference
def _pulse(t, t0, d, frac):
    d1, d2 = frac * d, d - frac * d
    if t0 <= t < t0 + d1:
        return -np.sin(np.pi * (t - t0) / d1)
    if t0 + d1 <= t <= t0 + d:
        return d1 / d2 * np.sin(np.pi * (t - t0 - d1) / d2)
    return 0.0


def _area_perimeter_gradients(x, cyc):
    p = x[cyc]
    nxt, prv = np.roll(p, -1, axis=0), np.roll(p, 1, axis=0)
    area = 0.5 * np.sum(p[:, 0] * nxt[:, 1] - nxt[:, 0] * p[:, 1])
    d_next, d_prev = nxt - p, p - prv
    l_next = np.linalg.norm(d_next, axis=1)
    l_prev = np.linalg.norm(d_prev, axis=1)
    perim = l_next.sum()
    g_area = 0.5 * np.stack([nxt[:, 1] - prv[:, 1], prv[:, 0] - nxt[:, 0]], axis=1)
    g_perim = d_prev / l_prev[:, None] - d_next / l_next[:, None]
    return area, perim, g_area, g_perim


def euler_reference(tracked, params, pulse, t_final, dt):
    """Independent forward Euler of the planar replay: areas and perimeters (F, C) at frames."""
    free = np.setdiff1d(np.arange(tracked.n_vertices), tracked.prescribed)
    cells = [np.asarray(c) for c in tracked.cells]
    modelled = [c for c, cyc in enumerate(cells) if np.isin(cyc, free).any()]
    x = tracked.positions[0].copy()
    A0 = {c: _area_perimeter_gradients(x, cells[c])[0] for c in modelled}
    P0 = {c: _area_perimeter_gradients(x, cells[c])[1] for c in modelled}
    A00, P00 = dict(A0), dict(P0)
    K_A = params.K_A_l0sq / params.l0 ** 2
    n_steps = int(round(t_final / dt))
    out_a, out_p = [], []
    frame_steps = {int(round(t / dt)): k for k, t in enumerate(tracked.times) if t <= t_final}
    for n in range(n_steps + 1):
        t = n * dt
        if n in frame_steps:
            a, p = polygon_areas_perimeters(x, cells)
            out_a.append(a)
            out_p.append(p)
        if n == n_steps:
            break
        grad = np.zeros_like(x)
        rates_a, rates_p = {}, {}
        for c in modelled:
            area, perim, ga, gp = _area_perimeter_gradients(x, cells[c])
            np.add.at(grad, cells[c], K_A * (area - A0[c]) * ga + params.K_P * (perim - P0[c])
                      * gp)
            rates_a[c] = -params.nu_A * (A0[c] - area) + params.m_A * A00[c]
            f = 0.0
            if c == pulse["cell"]:
                f = pulse["amplitude"] * P00[c] * _pulse(t, pulse["t0"], pulse["duration"],
                                                          pulse["fraction"])
            rates_p[c] = -params.nu_P * (P0[c] - perim) + f + params.m_P * P00[c]
        x = x.copy()
        x[free] -= dt * grad[free]
        for c in modelled:
            A0[c] += dt * rates_a[c]
            P0[c] += dt * rates_p[c]
        x[tracked.prescribed] = tracked.positions_at(min(t + dt, tracked.times[-1]))[
            tracked.prescribed]
    return np.array(out_a), np.array(out_p)


PARAMS = replace(PAPER_PARAMETERS, l0=1.0)


def test_planar_replay_matches_an_independent_euler_loop():
    tr = planar_tracks()
    rep = build_replay(tr, PARAMS, t_final=1.0)
    traj, ds = replay(rep, replay_options(space="plane", rtol=1e-9))
    assert traj.success and ds.attrs["space"] == "plane"
    assert len(rep.free) == 6 and len(rep.cells) == 7
    sim_a = ds["area"].values
    sim_p = ds["perimeter"].values
    errs = []
    for dt in (2e-3, 1e-3):
        ref_a, ref_p = euler_reference(tr, PARAMS, tr.pulses["perimeter"][0], 1.0, dt)
        errs.append(max(np.abs(ref_a - sim_a).max() / np.abs(sim_a).max(),
                        np.abs(ref_p - sim_p).max() / np.abs(sim_p).max()))
    # first order: halving Euler's step halves its distance to the adaptive solution
    assert errs[1] < 2e-4
    assert 1.6 < errs[0] / errs[1] < 2.4
    # the pulse did something the reference sees: the centre cell's perimeter moved off the data
    c = int(tr.pulses["perimeter"]["cell"][0])
    assert np.abs(sim_p[:, c] - tr.perimeters[:, c]).max() > 50 * errs[1] * sim_p.max()


def test_planar_replay_refuses_ida_and_names_the_fix():
    with pytest.raises(ReplayError, match="cvode-bdf"):
        replay_options("ida", space="plane")


def test_planar_tracks_round_trip_with_a_topology_per_frame(tmp_path):
    tr = planar_tracks(n_frames=3)
    # frame 2 with other cycles (each cycle starts one vertex later: the same polygons) and a
    # made-up T1 record: what is written is read back
    f2 = [np.roll(c, 1) for c in tr.cells]
    t1 = np.zeros(1, dtype=DATA_T1_DTYPE)
    t1[0] = (2, (0, 1), (2, 3), (4, 5), (6, 7))
    tr2 = validate_tracks(tr.times, tr.positions, tr.cells, tr.prescribed,
                          border_cells=tr.border_cells, areas=tr.areas, perimeters=tr.perimeters,
                          space="plane", frame_cells=[tr.cells, tr.cells, f2], data_t1=t1,
                          length_units="px", time_units="frame", attrs={"import_kind": "labels"})
    path = write_tracks(tr2, tmp_path / "t.nc")
    back = read_tracks(path)
    assert back.space == "plane" and back.dim == 2
    assert back.length_units == "px" and back.time_units == "frame"
    assert back.attrs["import_kind"] == "labels"
    np.testing.assert_array_equal(back.positions, tr2.positions)
    assert [c.tolist() for c in back.cells_at(2)] == [c.tolist() for c in f2]
    assert [c.tolist() for c in back.cells_at(1)] == [c.tolist() for c in tr.cells]
    for name in DATA_T1_DTYPE.names:
        np.testing.assert_array_equal(back.data_t1[name], t1[name])
    np.testing.assert_allclose(back.frame_areas()[0], tr.areas, rtol=1e-12)


def test_planar_positions_with_z_zero_are_accepted_and_z_nonzero_refused():
    tr = planar_tracks(n_frames=2)
    pos3 = np.concatenate([tr.positions, np.zeros(tr.positions.shape[:2] + (1,))], axis=2)
    ok = validate_tracks(tr.times, pos3, tr.cells, tr.prescribed, space="plane")
    assert ok.dim == 2
    pos3[1, 4, 2] = 0.5
    with pytest.raises(TissueError, match="vertex 4 has z = 0.5 at frame 1"):
        validate_tracks(tr.times, pos3, tr.cells, tr.prescribed, space="plane")


def test_a_vertex_missing_where_a_cell_uses_it_is_named():
    tr = planar_tracks(n_frames=2)
    pos = tr.positions.copy()
    pos[1, 3] = np.nan
    with pytest.raises(TissueError, match=r"vertex 3 has a non-finite coordinate at frame 1"):
        validate_tracks(tr.times, pos, tr.cells, tr.prescribed, space="plane")


def test_replay_stops_before_a_prescribed_vertex_vanishes():
    """A T1 of the data among prescribed vertices (the vertex no longer exists at frame 3):
    the replay refuses to run past it, naming the frame and the largest t_final it can do."""
    tr = planar_tracks(n_frames=4)
    v = int(tr.prescribed[0])
    extra = tr.positions[:, v:v + 1].copy()
    pos = np.concatenate([tr.positions, extra], axis=1)
    new = tr.n_vertices
    pos[3, v] = np.nan
    frame_cells = [tr.cells] * 3 + [[np.where(c == v, new, c) for c in tr.cells]]
    pos[:3, new] = np.nan
    tr2 = validate_tracks(tr.times, pos, tr.cells, np.r_[tr.prescribed, new],
                          border_cells=tr.border_cells, areas=tr.areas, perimeters=tr.perimeters,
                          space="plane", frame_cells=frame_cells, pulses=tr.pulses)
    with pytest.raises(ReplayError, match=rf"prescribed vertex {v} does not exist at frame 3 "
                                          r".*t_final = 0.5 h at most"):
        build_replay(tr2, PARAMS, t_final=0.75)
    rep = build_replay(tr2, PARAMS, t_final=0.5)
    traj, ds = replay(rep, replay_options(space="plane"), t1=T1Options(enabled=False))
    assert traj.success and ds.sizes["time"] == 3


def test_cells_the_model_does_not_hold_are_scored_on_the_data_cycles_of_each_frame():
    """A vertex of the data replaced by another between frames (as a T1 of the data does) in
    cells the model does not hold: the replay measures those cells on each frame's own cycles,
    so E1/E2 stay finite and those cells' areas are the data's (they were NaN, and the per-cell
    fits of ``fit --compare`` all failed, on an imported movie with T1s in its data)."""
    x0, cells, _ = hex_patch(rings=3)
    ring = np.array([round(np.hypot(*x0[c].mean(axis=0)) / np.sqrt(3)) for c in cells])
    border = np.flatnonzero(ring == 3)
    times = 0.25 * np.arange(4)
    pos = np.stack([x0 * (1 + 0.05 * t) for t in times])
    prescribed = np.unique(np.concatenate([cells[c] for c in border]))
    ring1 = np.unique(np.concatenate([cells[c] for c in np.flatnonzero(ring <= 1)]))
    ring2 = np.unique(np.concatenate([cells[c] for c in np.flatnonzero(ring == 2)]))
    v = int(np.setdiff1d(np.intersect1d(ring2, prescribed), ring1)[0])
    w = len(x0)
    pos = np.concatenate([pos, pos[:, v:v + 1]], axis=1)
    pos[2:, v] = np.nan
    pos[:2, w] = np.nan
    later = [np.where(np.asarray(c) == v, w, c) for c in cells]
    frame_cells = [cells, cells, later, later]
    areas, perims = polygon_areas_perimeters(np.nan_to_num(pos), cells)
    a2, p2 = polygon_areas_perimeters(np.nan_to_num(pos), later)
    areas[2:], perims[2:] = a2[2:], p2[2:]
    tr = validate_tracks(times, pos, cells, np.r_[prescribed, w], border_cells=border,
                         areas=areas, perimeters=perims, space="plane", frame_cells=frame_cells)
    centre = int(np.argmin(ring))
    rep = build_replay(tr, PARAMS, t_final=0.75, only_cell=centre)
    traj, ds = replay(rep, replay_options(space="plane"))
    assert traj.success and np.isfinite(ds.attrs["E1"]) and np.isfinite(ds.attrs["E2"])
    held = np.setdiff1d(np.arange(tr.n_cells), rep.cells)
    np.testing.assert_allclose(ds["area"].values[:, held], areas[:, held], rtol=1e-12)


def test_a_cell_whose_two_fits_failed_gets_no_verdict(monkeypatch):
    """fit --compare named 'perimeter' the better activity of cells whose two fits had both
    failed (NaN AIC): a failed fit never wins, and two failures give 'none'."""
    import importlib

    fitmod = importlib.import_module("vertexpulse.tracking.fit")

    def fake(tracked, base, cell, activity, *rest):
        aic = {(1, "perimeter"): 5.0, (1, "medial"): float("nan"),
               (2, "perimeter"): float("nan"), (2, "medial"): 3.0}.get((cell, activity),
                                                                       float("nan"))
        return {"cell": cell, "activity": activity, "aic": aic, "cost": aic}

    monkeypatch.setattr(fitmod, "_fit_cell", fake)
    rows = fitmod.fit_cells(planar_tracks(), PARAMS, cells=[1, 2, 3])
    assert [r["best"] for r in rows] == ["perimeter", "medial", "none"]


def test_a_one_based_tracks_file_is_read_as_one_based(tmp_path):
    """UGRID start_index = 1 in cell_vertices and frame_cell_vertices: the ids are shifted back
    (a 1-based file read as 0-based would shift every cycle by a vertex)."""
    import xarray as xr

    from vertexpulse.tracking.format import tracks_dataset

    tr = planar_tracks(n_frames=2)
    tr2 = validate_tracks(tr.times, tr.positions, tr.cells, tr.prescribed,
                          border_cells=tr.border_cells, space="plane",
                          frame_cells=[tr.cells, [np.roll(c, 1) for c in tr.cells]])
    ds = tracks_dataset(tr2)
    for name in ("cell_vertices", "frame_cell_vertices"):
        v = ds[name].values
        ds[name] = (ds[name].dims, np.where(v >= 0, v + 1, v), {**ds[name].attrs,
                                                                 "start_index": np.int32(1)})
    ds.to_netcdf(tmp_path / "one.nc")
    back = read_tracks(tmp_path / "one.nc")
    assert [c.tolist() for c in back.cells] == [list(c) for c in tr.cells]
    assert [c.tolist() for c in back.cells_at(1)] == [np.roll(c, 1).tolist() for c in tr.cells]
