"""Regenerate the golden run ``tests/data/golden_run.nc`` from ``golden_scene.toml``.

Run only when a deliberate change of the model's results is made, and say so in the commit::

    python tests/data/make_golden.py

The file is small (48 cells, 9 output times): positions, areas, perimeters, anisotropies, A0, P0
and energy of a run with a medial step, area plasticity and a perimeter pulse.
"""

from pathlib import Path

from vertexpulse import integrate
from vertexpulse import io
from vertexpulse.app import build, load_scene, to_toml

HERE = Path(__file__).resolve().parent


def golden_dataset():
    built = build(load_scene(HERE / "golden_scene.toml"))
    traj = integrate(built.model, built.options, built.output_times)
    ds = traj.to_xarray(scene_toml=to_toml(built.scene), seed=built.scene["tissue"]["seed"])
    return ds.drop_attrs(deep=False)


if __name__ == "__main__":
    io.write_dataset(golden_dataset(), HERE / "golden_run.nc")
    print(f"wrote {HERE / 'golden_run.nc'}")
