"""File formats: tissue JSON and UGRID netCDF, run datasets, atomic writes."""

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
]
