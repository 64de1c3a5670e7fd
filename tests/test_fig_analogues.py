"""Fig. 1B and Fig. 10 analogues on the killifish tracks (``studies/killifish/fig1b.py``,
``fig10.py``; README sections "Fig. 1B analogue" and "Fig. 10 analogue")."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

STUDY = Path(__file__).resolve().parents[1] / "studies" / "killifish"


def _load(name):
    spec = importlib.util.spec_from_file_location(f"killifish_{name}", STUDY / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def tracked(killifish_data):
    from vertexpulse.paper import load_killifish

    return load_killifish(killifish_data)


def test_fig1b_q_during_pulse(tracked):
    fig1b = _load("fig1b")
    windows = fig1b.pulse_windows(tracked)
    assert sorted(windows) == [12, 14, 17, 19, 22, 25, 28, 29, 30, 31, 32, 33, 37, 39, 44]
    times, Q, A, P = fig1b.measured_shapes(tracked, [22, 44])
    assert Q.shape == A.shape == P.shape == (56, 2)
    r22, r44 = fig1b.pulse_statistics(times, Q, A, P, windows, [22, 44])
    # cell 22 (the paper's Fig. 1 label is "fig.huevo_c22"): rounder while it contracts
    assert (r22["t0"], r22["t1"]) == pytest.approx((3.6, 5.7))
    assert r22["Q_t0"] == pytest.approx(0.7389, abs=1e-4)
    assert r22["Q_at_Amin"] == pytest.approx(0.8138, abs=1e-4)
    assert r22["dQ"] == pytest.approx(0.0645, abs=1e-4)
    assert (r22["A_min_in"], r22["P_min_in"]) == pytest.approx((0.6374, 0.7822), abs=1e-4)
    # cell 44, the deepest contraction: more elongated at its smallest area
    assert r44["dQ_Amin"] == pytest.approx(-0.0806, abs=1e-4)
    assert (r44["A_min_in"], r44["P_min_in"]) == pytest.approx((0.5144, 0.7346), abs=1e-4)


@pytest.mark.parametrize("cell, activity, cost, a_min, p_min", [
    (19, "perimeter", 0.0011770, 0.7780, 0.8860),
    (19, "medial", 0.016255, 0.8751, 0.9485),
    (28, "perimeter", 0.0053741, 0.8503, 0.9223),
    (28, "medial", 0.016645, 0.7736, 0.9927),
])
def test_fig10_quick(tracked, cell, activity, cost, a_min, p_min):
    """Two cells to 2 h at the stage-t1cells C1s (the 3-digit table): medial activity lowers
    the area as much as perimeter activity or more (cell 28) but barely the perimeter, and
    scores 3-14x worse (the paper's Fig. 10 claim)."""
    fig10 = _load("fig10")
    c1 = fig10.C1_TABLE[cell][fig10.ACTS.index(activity)]
    r = fig10.simulate_cell(tracked, cell, activity, c1, t_final=2.0)
    assert r["status"] == "success" and r["n_reached"] == 11
    assert r["cost"] == pytest.approx(cost, rel=1e-3)
    assert r["A"].min() == pytest.approx(a_min, abs=1e-3)
    assert r["P"].min() == pytest.approx(p_min, abs=1e-3)
