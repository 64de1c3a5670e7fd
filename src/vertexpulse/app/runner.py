"""Run one resolved scene into a labelled dataset: the path from a scene to a netCDF file.

:func:`run_scene` is what ``vertexpulse run`` does, minus the file: build the tissue and model
from the scene, integrate, convert the trajectory (with the resolved scene and versions attached).
Sweeps call the same function on every point.
"""

from __future__ import annotations

from vertexpulse.solve.driver import integrate
from vertexpulse.app.scene import build, to_toml

__all__ = ["run_scene", "run_built"]


def run_scene(scene: dict, *, progress: bool = False, tissue=None):
    """Build and integrate a resolved scene.

    Parameters
    ----------
    scene : dict
        A resolved scene (:func:`vertexpulse.app.scene.load_scene` or
        :func:`~vertexpulse.app.scene.resolve`).
    progress : bool
        Show a progress bar.
    tissue : Tissue, optional
        Use this tissue instead of building the scene's ``[tissue]`` (a sweep that shares one).

    Returns
    -------
    trajectory : Trajectory
    dataset : xarray.Dataset
        With attributes ``scene`` (resolved TOML), ``seed``, ``t_relax``, ``t_final``.
    built : BuiltScene
    """
    built = build(scene, tissue=tissue)
    traj, ds = run_built(built, progress=progress)
    return traj, ds, built


def run_built(built, *, progress: bool = False):
    """Integrate an already built scene (:func:`vertexpulse.app.scene.build`); returns
    ``(trajectory, dataset)`` as :func:`run_scene` does."""
    traj = integrate(built.model, built.options, built.output_times, t1=built.t1,
                     progress=progress)
    ds = traj.to_xarray(scene_toml=to_toml(built.scene), seed=built.scene["tissue"]["seed"],
                        shape_method=built.scene["output"]["shape"])
    ds.attrs.update(t_relax=built.scene["protocol"]["t_relax"],
                    t_final=built.scene["protocol"]["t_final"])
    return traj, ds
