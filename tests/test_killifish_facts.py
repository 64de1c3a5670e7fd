"""Sec. V facts measured on the killifish tracks (``studies/killifish/facts.py``, README "Sec. V
facts")."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

FACTS = Path(__file__).resolve().parents[1] / "studies" / "killifish" / "facts.py"


@pytest.fixture(scope="module")
def facts(killifish_data):
    spec = importlib.util.spec_from_file_location("killifish_facts", FACTS)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.measure(killifish_data)


def test_sphere_radius(facts):
    f = facts["first"]
    assert f["R"] == pytest.approx(593.5666, abs=1e-3)        # paper: R = 590 um
    assert f["rms"] < 1e-5
    assert facts["end"]["R_inner"] == pytest.approx(593.5666, abs=1e-3)
    assert facts["end"]["rms_inner"] < 1e-5
    assert facts["end"]["rms"] == pytest.approx(14.2, abs=0.1)   # border vertices leave it


def test_coverage(facts):
    assert facts["first"]["coverage"] == pytest.approx(0.118, abs=1e-3)    # paper: ~12 %
    assert facts["end"]["coverage"] == pytest.approx(0.130, abs=1e-3)      # paper: ~15 %
    assert facts["first"]["theta"] == pytest.approx(43.3, abs=0.1)
    assert facts["inner_growth"] == pytest.approx(1.499, abs=1e-3)


def test_counts(facts):
    assert (facts["n_cells"], facts["n_vertices"], facts["n_inner"], facts["n_border"]) == \
        (68, 134, 39, 29)
    assert (facts["n_pulse_rows"], facts["n_pulse_cells"], facts["n_pulse_on"]) == (15, 15, 15)
    assert facts["n_area_pulse_on"] == 0
    assert (facts["n_frames"], facts["k_end"]) == (145, 55)
    assert facts["dt"] == pytest.approx(0.2, abs=1e-12)
    assert facts["mean_edge"] == pytest.approx(62.7, abs=0.1)               # paper: ~50 um
