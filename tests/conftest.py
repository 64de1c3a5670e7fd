"""Test configuration: the ``slow`` marker is skipped unless ``--run-slow`` is given."""

from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[2] / "shared"
KILLIFISH = SHARED / "data" / "killifish"


#: target cell of the shared 48-cell run
RUN48_TARGET = 20


@pytest.fixture(scope="session")
def run48():
    """A 48-cell periodic run as a dataset: relaxation to t = 5, perimeter contraction
    (alpha_P = 0.5) of cell 20 to t = 10, outputs every 0.1 (CVODE BDF, rtol = atol = 1e-8)."""
    import numpy as np

    from vertexpulse import Protocol, SolverOptions, VertexEnergy, VertexModel, integrate
    from vertexpulse.tissue import regular_tissue

    t = regular_tissue(6, 8, seed=1)
    m = VertexModel(t, VertexEnergy(t, 1.0, 0.5, 0.1),
                    Protocol(t_final=10, t_relax=5, target_cells=(RUN48_TARGET,), alpha_P=0.5))
    opt = SolverOptions(method="cvode-bdf", rtol=1e-8, atol=1e-8)
    ds = integrate(m, opt, np.linspace(0, 10, 101)).to_xarray()
    ds.attrs.update(t_relax=5.0, t_final=10.0)
    return ds


def pytest_addoption(parser):
    parser.addoption("--run-slow", action="store_true", default=False,
                     help="also run tests marked slow")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--run-slow"):
        return
    skip = pytest.mark.skip(reason="slow: use --run-slow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
