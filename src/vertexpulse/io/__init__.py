"""File formats: tissue JSON and UGRID netCDF, run datasets, atomic writes; output targets
checked, locked and cleaned of dead writers' temporary files (:mod:`vertexpulse.io.locks`); the
provenance of study artefacts (:mod:`vertexpulse.io.artefacts`, imported by name: ``from
vertexpulse.io import artefacts``).

The names are imported when first used (lazy_loader, SPEC 1): checking and locking an output
(:mod:`~vertexpulse.io.locks`) does not import xarray and netCDF4 (:mod:`~vertexpulse.io.formats`).
"""

import lazy_loader

__getattr__, __dir__, __all__ = lazy_loader.attach(__name__, submod_attrs={
    "formats": [
        "read_tissue_json",
        "write_tissue_json",
        "tissue_from_dict",
        "tissue_to_dict",
        "mesh_dataset",
        "tissue_from_dataset",
        "read_tissue_netcdf",
        "write_tissue_netcdf",
        "write_dataset",
        "read_dataset",
        "atomic_path",
        "index_attrs",
        "model_units",
        "output_conventions",
    ],
    "locks": [
        "OutputError",
        "OutputLockedError",
        "check_output",
        "lock_path",
        "output_lock",
        "stale_temporaries",
        "remove_stale_temporaries",
    ],
})
