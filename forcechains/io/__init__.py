"""The HDF5 schema: the only h5py user of the package. Layout: docs/hdf5.md."""
from .store import (
    CONVENTIONS,
    SCHEMA_NAME,
    SCHEMA_VERSION,
    check_output,
    group_names,
    open_store,
    read_group,
    write_group,
)
from .packings import read_packing, read_packings, set_name, write_packing

__all__ = [
    "CONVENTIONS",
    "SCHEMA_NAME",
    "SCHEMA_VERSION",
    "check_output",
    "group_names",
    "open_store",
    "read_group",
    "write_group",
    "read_packing",
    "read_packings",
    "set_name",
    "write_packing",
]
