"""Scene resolution details that tests/test_plumbing_scene.py does not pin, each against a
written reference, not the schema's own constants:

- numbers: a number key given as a TOML integer resolves to a float, the type of the key's
  default (an invariant over every number key of the tables below: a scene that gives
  ``K_A = 2`` and one that leaves ``K_A`` out store the same kind of value, and the stored
  scene's TOML says ``2.0``);
- ``tissue.box``: any two positive finite lengths, however small;
- ``protocol.t_relax`` may equal ``protocol.t_final`` (the refusal says "is after": equal is not
  after; a run whose step comes at its last instant is a plain relaxation);
- defaults written outside the schema: ``output.max_gib`` 4 (module docstring of
  vertexpulse.app.scene, "default 4 GiB"), ``protocol.output_dt`` 0.1 (README: the default
  target run has "outputs every 0.1"), ``output.shape`` "area" (model note: the anisotropy is
  the ellipse with the same second moments of *area*), and a hexagonal tissue of 48 cells with
  ``cols``/``rows`` left out is 6 columns x 8 rows in Lx = 6 sqrt(3), Ly = 12 (model note,
  "Tissues").
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from vertexpulse.app import build, resolve
from vertexpulse.app.scene import to_toml
from vertexpulse.errors import SceneError

SQRT3 = np.sqrt(3.0)

#: every number key outside [solver] and [t1], with an integer value inside its range
INTEGER_VALUES = {
    "tissue": {"noise": 0, "phi": 0, "side": 2},
    "mechanics": {"K_A": 2, "K_P": 1, "J": 0},
    "protocol": {"t_relax": 1, "t_final": 3, "output_dt": 1},
    "activity": {"alpha_A": 0, "alpha_P": 0},
    "plasticity": {"nu_A": 1, "nu_P": 0},
    "expansion": {"m_A": -1, "m_P": 1},
    "output": {"max_gib": 8},
}


def test_integer_numbers_resolve_to_floats_like_their_defaults():
    given = resolve({t: dict(k) for t, k in INTEGER_VALUES.items()})
    default = resolve({})
    for table, keys in INTEGER_VALUES.items():
        for key, value in keys.items():
            got = given[table][key]
            assert type(got) is float and got == value, f"{table}.{key}: {got!r}"
            assert type(default[table][key]) is float, f"{table}.{key} default"
    back = tomllib.loads(to_toml(given))
    assert back["mechanics"]["K_A"] == 2.0 and type(back["mechanics"]["K_A"]) is float
    assert "K_A = 2.0" in to_toml(given)


def test_integer_pulse_numbers_resolve_to_floats():
    p = resolve({"pulses": [{"cell": 0, "t0": 1, "duration": 2, "amplitude": 1}]})["pulses"][0]
    for key, value in (("t0", 1.0), ("duration", 2.0), ("amplitude", 1.0)):
        assert type(p[key]) is float and p[key] == value, key
    assert type(p["cell"]) is int


def test_t_relax_may_equal_t_final_but_not_follow_it():
    s = resolve({"protocol": {"t_relax": 10.0, "t_final": 10.0}})
    assert s["protocol"]["t_relax"] == s["protocol"]["t_final"] == 10.0
    with pytest.raises(SceneError, match=r"protocol\.t_relax \(10\.5\) is after protocol\.t_final"):
        resolve({"protocol": {"t_relax": 10.5, "t_final": 10.0}})


def test_defaults_written_outside_the_schema():
    s = resolve({})
    assert s["output"]["max_gib"] == 4.0
    assert s["protocol"]["output_dt"] == 0.1
    assert s["output"]["shape"] == "area"
    assert s["tissue"]["box"] == [] and s["tissue"]["file"] == ""


def test_hexagonal_48_cells_without_cols_and_rows_is_6_by_8():
    built = build(resolve({"tissue": {"kind": "hexagonal", "cells": 48, "noise": 0.0},
                           "protocol": {"t_relax": 0.0, "t_final": 1.0, "output_dt": 1.0}}))
    t = built.tissue
    assert t.n_cells == 48 and t.n_vertices == 96
    np.testing.assert_allclose(np.asarray(t.box, dtype=float), [6 * SQRT3, 12.0], rtol=1e-14)


@pytest.mark.parametrize("box", [[1.0, 0.5], [0.25, 3], [1, 1]])
def test_any_positive_box_lengths_are_accepted(box):
    """``tissue.box``: two positive lengths, however small (no lower bound but 0)."""
    assert resolve({"tissue": {"box": box}})["tissue"]["box"] == [float(x) for x in box]


@pytest.mark.parametrize("box", [[0.0, 1.0], [1.0, -2.0], [1.0, float("inf")]])
def test_zero_negative_or_infinite_box_lengths_are_refused(box):
    with pytest.raises(SceneError, match=r"tissue\.box must be two positive lengths"):
        resolve({"tissue": {"box": box}})


def test_to_toml_keeps_the_pulses_so_the_scene_reruns_exactly():
    """The stored scene is rerun from its TOML (module docstring): resolving the TOML text again
    gives the same scene, pulses included; a scene without pulses writes no ``pulses`` key."""
    s = resolve({"pulses": [{"cell": 3, "quantity": "A", "t0": 1.0, "duration": 2.0,
                             "amplitude": 0.3, "fraction": 0.25}]})
    text = to_toml(s)
    back = tomllib.loads(text)
    assert back["pulses"] == [{"cell": 3, "quantity": "A", "t0": 1.0, "duration": 2.0,
                               "amplitude": 0.3, "fraction": 0.25}]
    assert resolve(back) == s
    plain = resolve({})
    assert "pulses" not in tomllib.loads(to_toml(plain))
    assert resolve(tomllib.loads(to_toml(plain))) == plain
