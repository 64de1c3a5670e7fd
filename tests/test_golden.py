"""A fresh run of the golden scene reproduces the checked-in golden netCDF."""

import importlib.util
from pathlib import Path

import numpy as np
import xarray as xr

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
