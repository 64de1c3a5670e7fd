"""studies/twin_noise/run.py: the noise model of the noise scan (common random numbers scaled
to each level), the 5 %-crossing interpolation, and a short noise-free twin fit of the four
globals that must recover the truth (PAPER_PARAMETERS) almost exactly."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from vertexpulse.paper import FitProblem, fit, synthetic_tracks

# the fits' replays on the compiled kernels (tests/conftest.py: compiled_kernels)
pytestmark = pytest.mark.usefixtures("compiled_kernels")

RUN = Path(__file__).resolve().parents[1] / "studies" / "twin_noise" / "run.py"


@pytest.fixture(scope="module")
def study():
    spec = importlib.util.spec_from_file_location("twin_noise_run", RUN)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def clean(study):
    return synthetic_tracks(study.TRUTH_SET, t_final=2.0, seed=study.TRACK_SEED)


def test_noise_is_one_draw_scaled_per_level(study, clean):
    a1 = study.noisy_tracks(clean, 0.01, 3)
    a4 = study.noisy_tracks(clean, 0.04, 3)
    ra1, ra4 = a1.areas / clean.areas - 1, a4.areas / clean.areas - 1
    rp1, rp4 = a1.perimeters / clean.perimeters - 1, a4.perimeters / clean.perimeters - 1
    np.testing.assert_allclose(ra4, 4 * ra1, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(rp4, 4 * rp1, rtol=1e-9, atol=1e-14)
    # area scatter = the level, perimeter scatter half of it
    assert np.std(ra1) == pytest.approx(0.01, rel=0.15)
    assert np.std(rp1) == pytest.approx(0.005, rel=0.15)
    # other realisations draw other noise; level 0 is the clean tracks
    assert not np.allclose(study.noisy_tracks(clean, 0.01, 4).areas, a1.areas)
    np.testing.assert_array_equal(study.noisy_tracks(clean, 0.0, 3).areas, clean.areas)


def test_crossing(study):
    lv = np.array([0.0, 0.01, 0.02, 0.04])
    lev, how = study.crossing(lv, np.array([0.0, 0.02, 0.04, 0.08]))
    assert how == "interpolated" and lev == pytest.approx(0.025)
    lev, how = study.crossing(lv, np.array([0.0, 0.10, 0.2, 0.4]))
    assert how == "extrapolated" and lev == pytest.approx(0.005)
    assert study.crossing(lv, np.array([0.0, 0.01, 0.01, 0.02]))[1] == "not reached"


# ~10 s; quick equivalents: the noisy three-global twin within 8 % (tests/test_fit.py) and the
# CLI fit recovering a noise-free K_P to 1e-4 (tests/test_fit_pulses.py)
@pytest.mark.slow
def test_noise_free_twin_of_the_four_globals_is_exact(study, clean):
    """Noise-free, 0..2 h, started 10 % off: every global to 1e-4 relative (measured < 2e-5
    from 35 % off in the study's quick run)."""
    names = study.NAMES
    truth = study.truth_vector()
    start = study.start_parameters(factors=(1.1, 0.9, 1.1, 0.9))
    prob = FitProblem(clean, start, global_names=names, t_final=2.0)
    res = fit(prob)
    np.testing.assert_allclose(res.x, truth, rtol=1e-4)
    assert res.cost < 1e-10 * res.cost0
