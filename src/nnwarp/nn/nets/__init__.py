"""Nets shipped with nnwarp, trained by `scripts/make_shipped_nets.sh` on the authors' beam
(the paper's recipe), ``neo-hookean-T``, trained by `scripts/make_t_net.sh` on a generated T
(for shapes whose domain graph is the T's, `nnwarp.evaluate.isomorphism`), and
``neo-hookean-family``, trained by `scripts/make_family_net.sh` on the training family of
`nnwarp.data.family` (several shapes and anchor layouts, loads from every direction)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from nnwarp.errors import NetFileError
from nnwarp.nn.netfile import load_net

SHIPPED = ("corotational", "stvk", "neo-hookean", "neo-hookean-T", "neo-hookean-family")
MATERIAL_OF = {  # nets named for their training model too
    "neo-hookean-T": "neo-hookean",
    "neo-hookean-family": "neo-hookean",
}


def shipped_net_path(material: str) -> Path:
    """Path of a shipped net: a material ("corotational", "stvk", "neo-hookean"),
    "neo-hookean-T" (the Neo-Hookean net trained on the T) or "neo-hookean-family"."""
    if not isinstance(material, str):
        raise NetFileError(
            str(material), f"a shipped net is named by a string; choose from {SHIPPED}"
        )
    key = material.lower().replace("_", "-")
    if key.startswith("neohookean"):  # "neohookean", "neohookean-family", ...
        key = "neo-hookean" + key[len("neohookean") :]
    key = {"corot": "corotational", "neo-hookean-t": "neo-hookean-T"}.get(key, key)
    if key not in SHIPPED:
        raise NetFileError(material, f"no shipped net for this material; choose from {SHIPPED}")
    path = Path(str(resources.files(__package__) / f"{key}.npz"))
    if not path.is_file():
        raise NetFileError(path, "shipped net is missing from the installation")
    return path


def load_shipped_net(material: str):  # noqa: ANN201 - returns nnwarp.nn.mlp.MLP
    """The shipped net of a material, validated (its metadata must name that material)."""

    path = shipped_net_path(material)
    return load_net(path, expect_material=MATERIAL_OF.get(path.stem, path.stem))
