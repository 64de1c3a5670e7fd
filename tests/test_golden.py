"""A fresh run of the golden scene reproduces the checked-in golden netCDF.

The golden file ``tests/data/golden_run.nc`` is the output of this code on
``tests/data/golden_scene.toml`` (48 noisy hexagons, seed 7; a medial step alpha_A = 0.3 on
cell 11 at t_relax = 0.5, area plasticity nu_A = 1, a perimeter pulse on cell 30; CVODE BDF,
sparse, rtol = atol = 1e-10; outputs every 0.25 to t = 2). It is a determinism check, not a
reference: it says that the numbers did not move, never that they are right (the closed-form and
independent-integrator tests in test_dynamics.py, test_plumbing_*.py and test_energy.py do that).

Regenerating it
---------------
Only for a deliberate change of the model's results, from the repository root with the
package's environment::

    python tests/data/make_golden.py

and say so in the commit message, with the reason. Before committing the new file, check by
hand (comparing the old file, ``git show HEAD:tests/data/golden_run.nc``, with the new one):

1. the dimensions are the same (time 9, cell 48, vertex 96, max_cell_vertices 6, spatial 2,
   segment 5; a new format may only add some) and ``time`` is still exactly 0, 0.25, ..., 2;
2. which variables moved and by how much (max |new - old| of position, cell_area,
   cell_perimeter, cell_anisotropy, A0, P0, energy against this test's rtol 1e-7, atol 1e-8),
   and that the deliberate change explains it (a solver or tolerance change moves every
   variable by about the tolerance; a model change moves the cells it acts on most);
3. the run still exercises every part: A0 of cell 11 jumps to 0.7 A0(0) just after t = 0.5
   (the output at 0.5 is before the jump) and then relaxes towards the area with plasticity
   (0.748 A0(0) at t = 0.75, 0.844 at t = 2), P0 of cell 30 dips during the pulse
   (t = 0.6 to 1.6; 0.898 P0(0) at t = 1) and is back at P0(0) after it (the pulse's integral
   is zero), every other cell's P0 stays at P0(0);
4. the invariants hold at every time: the cell areas sum to the box area 6 sqrt(3) x 12, the
   anisotropy is in (0, 1];
5. the independent tests above still pass on the new code (if one fails, the golden file must
   not be regenerated: the change is a bug).
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

# the oracle checks on both kernels: compiled (the default) and numpy (tests/conftest.py)
pytestmark = pytest.mark.usefixtures("each_kernels")

DATA = Path(__file__).resolve().parent / "data"


def test_golden_run_is_reproduced():
    spec = importlib.util.spec_from_file_location("make_golden", DATA / "make_golden.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    fresh = mod.golden_dataset()
    with xr.open_dataset(DATA / "golden_run.nc") as gold:
        # the golden file's dimensions (later formats only add some: t1, topology, ...)
        assert {d: fresh.sizes[d] for d in gold.sizes} == dict(gold.sizes)
        for name in ("position", "cell_area", "cell_perimeter", "cell_anisotropy", "A0", "P0",
                     "energy"):
            np.testing.assert_allclose(fresh[name].values, gold[name].values, rtol=1e-7,
                                       atol=1e-8, err_msg=name)
        np.testing.assert_array_equal(fresh.time.values, gold.time.values)
        # the run exercised every part: step, plasticity and pulse all moved A0/P0
        assert abs(gold.A0.values[-1, 11] / gold.A0.values[0, 11] - 0.7) > 1e-3
        assert abs(gold.P0.values[4, 30] - gold.P0.values[0, 30]) > 1e-2
        # the hand checks 3 and 4 of the docstring that need no judgement
        p0 = gold.P0.values
        others = np.delete(p0, 30, axis=1)
        np.testing.assert_array_equal(others, np.broadcast_to(others[0], others.shape))
        assert abs(p0[-1, 30] / p0[0, 30] - 1) < 1e-6          # the pulse integrates to zero
        np.testing.assert_allclose(gold.cell_area.sum("cell").values, 6 * np.sqrt(3.0) * 12,
                                   rtol=1e-12)
        assert 0 < gold.cell_anisotropy.min() and gold.cell_anisotropy.max() <= 1
