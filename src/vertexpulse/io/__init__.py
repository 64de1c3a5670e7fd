"""File formats: tissue JSON and UGRID netCDF, run datasets, atomic writes; output targets
checked, locked and cleaned of dead writers' temporary files (:mod:`vertexpulse.io.locks`); the
provenance of study artefacts (:mod:`vertexpulse.io.artefacts`, imported by name: ``from
vertexpulse.io import artefacts``)."""

from vertexpulse.io.formats import (
    read_tissue_json,
    write_tissue_json,
    tissue_from_dict,
    tissue_to_dict,
    mesh_dataset,
    tissue_from_dataset,
    read_tissue_netcdf,
    write_tissue_netcdf,
    write_dataset,
    read_dataset,
    atomic_path,
)
from vertexpulse.io.locks import (
    OutputError,
    OutputLockedError,
    check_output,
    lock_path,
    output_lock,
    stale_temporaries,
    remove_stale_temporaries,
)

__all__ = [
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
    "OutputError",
    "OutputLockedError",
    "check_output",
    "lock_path",
    "output_lock",
    "stale_temporaries",
    "remove_stale_temporaries",
]
