"""The ``[[colliders]]`` tables of a scene file: parsing, checking, building.

Each table has a ``type`` and that type's keys (`COLLIDER_KEYS`), all with an optional
``friction`` (Coulomb mu, default 0)::

    [[colliders]]
    type = "plane"
    point = [0.0, -1.3, 0.0]
    normal = [0.0, 1.0, 0.0]
    friction = 0.5

``"sphere"`` takes ``center`` and ``radius``, ``"box"`` ``min`` and ``max``, ``"mesh"``
``path`` (a closed OBJ/OFF/STL/PLY surface, relative to the scene file). A bad table is a
`ParameterError` that names the table (``[[colliders]] #2 (sphere)``) and the key.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nnwarp.contact.colliders import Box, Collider, MeshCollider, Plane, Sphere
from nnwarp.errors import MeshError, NNWarpError, ParameterError

__all__ = ["COLLIDER_KEYS", "ColliderSpec", "parse_colliders"]

COLLIDER_KEYS: dict[str, tuple[str, ...]] = {
    "plane": ("point", "normal"),
    "sphere": ("center", "radius"),
    "box": ("min", "max"),
    "mesh": ("path",),
}
"""The keys each collider ``type`` needs (besides ``type`` and the optional ``friction``)."""


@dataclass(frozen=True)
class ColliderSpec:
    """One checked ``[[colliders]]`` table.

    Parameters
    ----------
    type : a `COLLIDER_KEYS` key.
    params : its keys (vectors as lists of floats, radius a float, path a string).
    friction : Coulomb coefficient, >= 0.
    label : the table's name in messages, e.g. ``"[[colliders]] #1 (plane)"``.
    """

    type: str
    params: dict[str, Any] = field(default_factory=dict)
    friction: float = 0.0
    label: str = "[[colliders]]"

    def to_dict(self) -> dict[str, Any]:
        """The table as TOML-like data."""
        return {"type": self.type, **self.params, "friction": self.friction}

    def build(self, resolve: Callable[[str], str] = str) -> Collider:
        """The collider; ``resolve`` maps a mesh ``path`` to a file (e.g. relative to
        the scene's folder).

        Raises
        ------
        ParameterError
            On a mesh file that cannot be read or is not a closed surface; names the
            table and the resolved file (absolute).
        """
        p, mu = self.params, self.friction
        if self.type == "plane":
            return Plane(p["point"], p["normal"], mu)
        if self.type == "sphere":
            return Sphere(p["center"], p["radius"], mu)
        if self.type == "box":
            return Box(p["min"], p["max"], mu)
        try:  # the file resolved, absolute: a message shows where it was looked for
            return MeshCollider.from_file(Path(resolve(p["path"])).absolute(), mu)
        except (MeshError, NNWarpError, OSError) as exc:
            raise ParameterError(f"{self.label} path: {exc}") from None


def _vector(value: Any, label: str, key: str) -> list[float]:
    ok = isinstance(value, list) and len(value) == 3
    ok = ok and all(isinstance(x, int | float) and not isinstance(x, bool) for x in value)
    if not ok or not all(math.isfinite(x) for x in value):
        raise ParameterError(f"{label} {key} must be a list of 3 numbers, got {value!r}")
    return [float(x) for x in value]


def _number(value: Any, label: str, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ParameterError(f"{label} {key} must be a finite number, got {value!r}")
    return float(value)


def _table(entry: dict[str, Any], label: str) -> ColliderSpec:
    kind = entry.get("type")
    if kind not in COLLIDER_KEYS:
        raise ParameterError(
            f"{label} type must be one of {', '.join(COLLIDER_KEYS)}, got {kind!r}"
        )
    label = f"{label} ({kind})"
    needed = COLLIDER_KEYS[kind]
    allowed = ("type", *needed, "friction")
    bad = [k for k in entry if k not in allowed]
    if bad:
        raise ParameterError(f"{label} unknown key {bad[0]!r}; allowed: {', '.join(allowed)}")
    missing = [k for k in needed if k not in entry]
    if missing:
        raise ParameterError(f"{label} needs {' and '.join(needed)}; {missing[0]!r} is missing")
    friction = _number(entry.get("friction", 0.0), label, "friction")
    if friction < 0:
        raise ParameterError(f"{label} friction must be >= 0, got {friction!r}")
    params: dict[str, Any] = {}
    for key in needed:
        value = entry[key]
        if key == "radius":
            params[key] = _number(value, label, key)
        elif key == "path":
            if not isinstance(value, str) or not value.strip():
                raise ParameterError(f"{label} path must be a non-empty string, got {value!r}")
            params[key] = value
        else:
            params[key] = _vector(value, label, key)
    spec = ColliderSpec(kind, params, friction, label)
    if kind != "mesh":  # the geometry's own checks (zero normal, min < max, radius > 0)
        try:
            spec.build()
        except ParameterError as exc:
            raise ParameterError(f"{label}: {exc}") from None
    return spec


def parse_colliders(entries: Any, where: str = "") -> tuple[ColliderSpec, ...]:
    """Check a scene's ``colliders`` value (a list of tables).

    Parameters
    ----------
    entries : the parsed TOML value of ``colliders``.
    where : prefix of messages, e.g. ``"scene.toml: "``.

    Returns
    -------
    The checked tables, in order (a mesh file is read only by `ColliderSpec.build`).
    """
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise ParameterError(f"{where}colliders must be [[colliders]] tables")
    return tuple(_table(e, f"{where}[[colliders]] #{i + 1}") for i, e in enumerate(entries))
