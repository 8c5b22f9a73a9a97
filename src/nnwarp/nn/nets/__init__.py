"""Nets shipped with nnwarp, trained by `scripts/make_shipped_nets.sh` on the authors' beam."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from nnwarp.errors import NetFileError

SHIPPED = ("corotational", "stvk", "neo-hookean")


def shipped_net_path(material: str) -> Path:
    """Path of the shipped net for a material ("corotational", "stvk", "neo-hookean")."""
    key = material.lower().replace("_", "-")
    key = {"corot": "corotational", "neohookean": "neo-hookean"}.get(key, key)
    if key not in SHIPPED:
        raise NetFileError(material, f"no shipped net for this material; choose from {SHIPPED}")
    path = Path(str(resources.files(__package__) / f"{key}.npz"))
    if not path.is_file():
        raise NetFileError(path, "shipped net is missing from the installation")
    return path


def load_shipped_net(material: str):  # noqa: ANN201 - returns nnwarp.nn.mlp.MLP
    """The shipped net of a material, validated (its metadata must name that material)."""
    from nnwarp.nn.netfile import load_net

    path = shipped_net_path(material)
    return load_net(path, expect_material=path.stem)
