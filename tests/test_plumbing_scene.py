"""Scene defaults, ranges and the output grid (issue 24), against the values written down, not
the code's own constants.

Where each expected value comes from:

- ``/work/shared/notes/model.md`` (the model note): units ``K_A = 1`` and ``a = 1`` (the side
  of the regular hexagon); the regular tissue's noise ``sigma = a/10``; the irregular tissue's
  hard-disk area fraction ``phi = 0.71`` and at least ``10^3`` sweeps; the nonlinear protocol
  on 494 cells, ``t_relax = 5``, ``t_final = 10``, step activity ``alpha = 0.5``; T1 defaults
  ``l_T1 = 0.01`` x the mean initial edge and ``l_new = 1.5 l_T1``.
- the README: the default scene is the 494-cell irregular tissue of seed 1 with perimeter
  activity ``alpha_P = 0.5`` on its central cell, relaxed to t = 5 and run to t = 10; its
  "From Python" example and the shared 48-cell run use ``p = K_P = 0.5`` and ``j = J = 0.1``,
  the moduli of the default scene.
- the paper (arXiv:2106.00824, Sec. II): ``A0 <- (1 - alpha_A) A0``, so an activity is a
  fraction in [0, 1).
"""

from __future__ import annotations

import numpy as np
import pytest

from vertexpulse.app import build, load_scene, resolve
from vertexpulse.errors import SceneError

SQRT3 = np.sqrt(3.0)

#: the documented defaults (module docstring), table -> key -> value
DOCUMENTED = {
    "tissue": {"kind": "voronoi", "cells": 494, "noise": 0.1, "phi": 0.71, "sweeps": 1000,
               "side": 1.0, "seed": 1},
    "mechanics": {"K_A": 1.0, "K_P": 0.5, "J": 0.1},
    "protocol": {"t_relax": 5.0, "t_final": 10.0},
    "plasticity": {"nu_A": 0.0, "nu_P": 0.0},
    "expansion": {"m_A": 0.0, "m_P": 0.0},
    "t1": {"enabled": True, "threshold": 0.01, "new_length": 0.015},   # 1.5 l_T1
}


@pytest.mark.parametrize("source", ["schema", "default scene"])
def test_defaults_are_the_documented_values(source):
    """Both the key defaults (a scene that leaves a key out) and the embedded default scene."""
    scene = resolve({}) if source == "schema" else load_scene(None)
    for table, keys in DOCUMENTED.items():
        for key, value in keys.items():
            assert scene[table][key] == value, f"{table}.{key}"
    act = scene["activity"]
    if source == "schema":                  # no activity unless a scene asks for it
        assert act["alpha_A"] == 0.0 and act["alpha_P"] == 0.0
    else:                                   # the README's default scene
        assert act == {"cells": "central", "alpha_A": 0.0, "alpha_P": 0.5}


def test_default_moduli_reach_the_energy():
    """The moduli a scene builds, read back from the energy of a hexagon of side 1 (a = 1)
    scaled by 1.1: E = K_A/2 (0.21 A)^2 + K_P/2 (0.1 P)^2 + J (6.6), A = 3 sqrt(3)/2, P = 6
    (A0 and P0 are the un-scaled area and perimeter; J counts each edge once)."""
    built = build(resolve({"tissue": {"kind": "hexagon"}}))
    r = 1.1 * built.tissue.vertices
    m = built.model
    e = m.energy.energy(r, m.A0_init, m.P0_init)
    area, perim = 1.5 * SQRT3, 6.0
    k_a, k_p, j = 1.0, 0.5, 0.1
    expect = 0.5 * k_a * (0.21 * area) ** 2 + 0.5 * k_p * (0.1 * perim) ** 2 + j * 6.6
    assert e == pytest.approx(expect, rel=1e-13)


@pytest.mark.parametrize("key", ["activity.alpha_A", "activity.alpha_P", "tissue.phi"])
@pytest.mark.parametrize("value", [1.5, 1.0001, -0.1])
def test_fractions_outside_zero_one_are_refused(key, value):
    table, name = key.split(".")
    with pytest.raises(SceneError, match=rf"{table}\.{name} must be"):
        resolve({table: {name: value}})


@pytest.mark.parametrize("key", ["activity.alpha_A", "activity.alpha_P", "tissue.phi"])
def test_fractions_inside_are_accepted(key):
    table, name = key.split(".")
    for value in (0.0, 0.5, 0.99):
        assert resolve({table: {name: value}})[table][name] == value


@pytest.mark.parametrize("key, value", [
    ("mechanics.K_A", 0.0), ("mechanics.K_A", -1.0), ("mechanics.K_P", -0.1),
    ("mechanics.J", -0.1), ("protocol.t_final", 0.0), ("protocol.output_dt", 0.0),
    ("protocol.output_dt", -0.1), ("plasticity.nu_A", -1.0), ("plasticity.nu_P", -1.0),
    ("tissue.noise", -0.1), ("tissue.cells", 0)])
def test_out_of_range_numbers_are_refused(key, value):
    table, name = key.split(".")
    with pytest.raises(SceneError, match=rf"{table}\.{name} must be"):
        resolve({table: {name: value}})


def test_expansion_rates_take_either_sign_and_moduli_may_be_zero():
    s = resolve({"expansion": {"m_A": -0.05, "m_P": 0.02}, "mechanics": {"K_P": 0.0, "J": 0}})
    assert (s["expansion"]["m_A"], s["expansion"]["m_P"]) == (-0.05, 0.02)
    assert s["mechanics"]["K_P"] == 0.0 and s["mechanics"]["J"] == 0.0


@pytest.mark.parametrize("t_final, dt, n", [(0.7, 0.1, 7), (0.3, 0.1, 3), (10.0, 0.1, 100),
                                            (2.0, 0.25, 8), (1.0, 1.0, 1)])
def test_output_grid_is_every_output_dt(t_final, dt, n):
    """t_final / output_dt whole: n + 1 outputs at exactly k output_dt (0.7 / 0.1 is
    6.9999999999999991 in floating point, 0.3 / 0.1 is 2.9999999999999996: the grid must not
    round down to 6 intervals of 0.1167 or 2 of 0.15)."""
    built = build(resolve({"tissue": {"kind": "hexagon"},
                           "protocol": {"t_relax": 0.0, "t_final": t_final, "output_dt": dt}}))
    times = built.output_times
    assert len(times) == n + 1
    np.testing.assert_allclose(times, dt * np.arange(n + 1), rtol=0, atol=1e-12)
    assert times[-1] == t_final


def test_t_relax_off_the_grid_is_added_once_and_on_the_grid_not_twice():
    spec = {"tissue": {"kind": "hexagon"}, "protocol": {"t_final": 1.0, "output_dt": 0.1}}
    off = build(resolve({**spec, "protocol": {**spec["protocol"], "t_relax": 0.25}}))
    np.testing.assert_allclose(off.output_times, np.sort(np.r_[0.1 * np.arange(11), 0.25]),
                               rtol=0, atol=1e-12)
    on = build(resolve({**spec, "protocol": {**spec["protocol"], "t_relax": 0.3}}))
    np.testing.assert_allclose(on.output_times, 0.1 * np.arange(11), rtol=0, atol=1e-12)
