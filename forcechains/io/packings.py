"""Packings in the store: /packings/<set>/<index>, one group per packing."""
from __future__ import annotations

from ..records import Packing
from .store import group_names, read_group, write_group


def set_name(law, pressure, polydispersity, n_particles, friction=None, start="random"):
    """Canonical parameter-set name, e.g. 'hertz_p1e-03_d0.20_n10000' ('..._lattice' for that start)."""
    name = f"{law}_p{pressure:.0e}_d{polydispersity:.2f}_n{n_particles}"
    if friction is not None:
        name += f"_mu{friction:g}"
    if start != "random":
        name += f"_{start}"
    return name


def write_packing(f, set_, index, packing: Packing):
    """Write one packing atomically to /packings/<set_>/<index:06d>."""
    arrays = {"positions": packing.positions, "radii": packing.radii}
    if packing.spring_pairs is not None:
        arrays["spring_pairs"] = packing.spring_pairs
        arrays["spring_forces"] = packing.spring_forces
    write_group(
        f,
        f"packings/{set_}/{index:06d}",
        arrays,
        {
            "box_length": packing.box_length,
            "law": packing.law,
            "params": packing.params,
            "info": packing.info,
        },
    )


def read_packing(f, path) -> Packing:
    arrays, attrs = read_group(f, path)
    return Packing(
        positions=arrays["positions"],
        radii=arrays["radii"],
        box_length=attrs["box_length"],
        law=attrs["law"],
        params=attrs.get("params", {}),
        info=attrs.get("info", {}),
        spring_pairs=arrays.get("spring_pairs"),
        spring_forces=arrays.get("spring_forces"),
    )


def read_packings(f, set_=None):
    """Yield (set name, index, Packing) for every packing, or those of one set."""
    sets = [set_] if set_ is not None else group_names(f, "packings")
    for s in sets:
        for idx in group_names(f, f"packings/{s}"):
            yield s, int(idx), read_packing(f, f"packings/{s}/{idx}")
