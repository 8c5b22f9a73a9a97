"""Nets shipped with nnwarp, trained by `scripts/make_shipped_nets.sh` on the authors' beam
(the paper's recipe), ``neo-hookean-T``, trained by `scripts/make_t_net.sh` on a generated T
(for shapes whose domain graph is the T's, `nnwarp.evaluate.isomorphism`), and
``neo-hookean-family``, trained by `scripts/make_family_net.sh` on the training family of
`nnwarp.data.family` (several shapes and anchor layouts, loads from every direction)."""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from nnwarp.errors import NetFileError
from nnwarp.nn.netfile import load_net

SHIPPED = ("corotational", "stvk", "neo-hookean", "neo-hookean-T", "neo-hookean-family")
FAMILY_NET = "neo-hookean-family"
"""The family-trained Neo-Hookean net (`nnwarp.data.family`)."""

MATERIAL_OF = {  # nets named for their training model too
    "neo-hookean-T": "neo-hookean",
    "neo-hookean-family": "neo-hookean",
}


def shipped_name(name: str) -> str | None:
    """The shipped net a name means (`SHIPPED`; also "neohookean", "neo_hookean_family",
    "corot", ...), or None."""
    key = name.lower().replace("_", "-")
    if key.startswith("neohookean"):  # "neohookean", "neohookean-family", ...
        key = "neo-hookean" + key[len("neohookean") :]
    key = {"corot": "corotational", "neo-hookean-t": "neo-hookean-T"}.get(key, key)
    return key if key in SHIPPED else None


def shipped_net_path(material: str) -> Path:
    """Path of a shipped net: a material ("corotational", "stvk", "neo-hookean"),
    "neo-hookean-T" (the Neo-Hookean net trained on the T) or "neo-hookean-family"."""
    if not isinstance(material, str):
        raise NetFileError(
            str(material), f"a shipped net is named by a string; choose from {SHIPPED}"
        )
    key = shipped_name(material)
    if key is None:
        raise NetFileError(material, f"no shipped net for this material; choose from {SHIPPED}")
    path = Path(str(resources.files(__package__) / f"{key}.npz"))
    if not path.is_file():
        raise NetFileError(path, "shipped net is missing from the installation")
    return path


def net_file(spec: str | os.PathLike[str], name: str | None = None) -> Path:
    """The file of a net named by a path or by a shipped net's name (``--net``, a scene's
    ``[method] net``): ``spec`` where a file is there, else the shipped net called ``name``
    (default ``spec``; a scene passes the path taken from its folder as ``spec`` and the
    name as written as ``name``), e.g. ``neo-hookean-family``.

    Raises
    ------
    NetFileError
        If there is no such file and the name is no shipped net's; lists those names.
    """
    path = Path(spec)
    if path.exists():
        return path
    key = shipped_name(str(spec if name is None else name))
    if key is None:
        raise NetFileError(
            path, f"no such network file, nor the name of a shipped net ({', '.join(SHIPPED)})"
        )
    return shipped_net_path(key)


def load_net_by_name_or_path(
    spec: str | os.PathLike[str], name: str | None = None, *, expect_material: str | None = None
):  # noqa: ANN201 - returns nnwarp.nn.mlp.MLP
    """The net of a file or of a shipped net's name (`net_file`), validated (`load_net`;
    ``expect_material``: the net must be for this material)."""
    return load_net(net_file(spec, name), expect_material=expect_material)


def load_shipped_net(material: str):  # noqa: ANN201 - returns nnwarp.nn.mlp.MLP
    """The shipped net of a material, validated (its metadata must name that material)."""

    path = shipped_net_path(material)
    return load_net(path, expect_material=MATERIAL_OF.get(path.stem, path.stem))
