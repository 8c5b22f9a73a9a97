"""One simulation set-up: the elastic body, its time stepping and its loads, and the
library's defaults.

Every driver (scenes, `nnwarp compare`, `nnwarp bench`, the demo, the viewer, the
benchmarks) describes what it simulates with a `Setup` and builds the simulator from it
through `nnwarp.sim.registry.build`; no driver passes ``young`` or ``rayleigh`` to a
simulator class itself. The defaults below are the only ones: scene files, the CLI's
options and `nnwarp.evaluate.compare.CompareConfig` read them from here.

Defaults (SI units; the shipped examples are unit-sized, so E is small):

=====================  ======================  =========================================
name                   value                   what
=====================  ======================  =========================================
`MATERIAL`             "neo-hookean"           full FEM's material and the shipped net's
`YOUNG`                5e3 Pa                  Young's modulus
`POISSON`              0.3                     Poisson's ratio
`DENSITY`              1.0 kg/m^3              mass density (also gravity's, `Setup.forces`)
`INTEGRATOR`           "implicit-euler"        time integrator (or "newmark")
`DT`                   0.01 s                  time step
`RAYLEIGH`             (4.0, 0.01)             (alpha, beta): C = alpha M + beta K
`DAMPING`              "rest"                  the K of full and co-rotational FEM's damping
`REFERENCE_DAMPING`    "tangent"               the same in the accuracy studies' reference
`GRAVITY`              (0, -9.81, 0) m/s^2     the default load
=====================  ======================  =========================================

The simulator classes take the same defaults for their own constructor arguments.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from nnwarp.errors import ParameterError, real_number
from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.loads import (
    CircularField,
    DirectionalField,
    ForceField,
    Gravity,
    PointForces,
    load_forces,
)
from nnwarp.fem.materials import Material, check_density, material_by_name
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.sim.integrators import Integrator, integrator_by_name
from nnwarp.sim.prescribed import Prescribed, PrescribedDisplacements

__all__ = [
    "CANCELLED",
    "DAMPING",
    "DENSITY",
    "DT",
    "GRAVITY",
    "INTEGRATOR",
    "MATERIAL",
    "POISSON",
    "RAYLEIGH",
    "REFERENCE_DAMPING",
    "YOUNG",
    "Body",
    "Setup",
    "Stepping",
]

MATERIAL = "neo-hookean"
YOUNG = 5e3
POISSON = 0.3
DENSITY = 1.0
INTEGRATOR = "implicit-euler"
DT = 0.01
RAYLEIGH = (4.0, 0.01)
DAMPING = "rest"
GRAVITY = (0.0, -9.81, 0.0)

CANCELLED = 1e-9
"""Summed forces at most this share of the sum of their sizes have no direction
(`Setup.summed_forces`): round-off of loads that cancel (a pressure on the whole
surface of the beam summed to 5e-18 of its size, and NNWarp's features took that
round-off's direction)."""

REFERENCE_DAMPING = "tangent"
"""The K of the Rayleigh damping of the accuracy studies' full FEM reference (``nnwarp
compare``, ``evaluate``, ``isomorphism``, benchmarks/dynamics.py): the step's tangent,
which does not damp rigid rotation, where `DAMPING` (simulate, scenes, timings) keeps K0.
The argument is in `nnwarp.evaluate.reference`."""

DAMPING_MODELS = ("rest", "tangent")
"""Stiffness in the Rayleigh damping of the nonlinear simulators (`FullSimulator`,
`CorotationalLinearSimulator`): the rest stiffness K0, or the step's tangent."""


def check_damping(damping: str) -> str:
    """A `DAMPING_MODELS` name, or ParameterError listing them."""
    if damping not in DAMPING_MODELS:
        raise ParameterError(
            f"unknown damping {damping!r}; choose from {', '.join(DAMPING_MODELS)}"
        )
    return damping


@dataclass(frozen=True, eq=False)
class Body:
    """The elastic body: rest mesh, its constraints and material.

    Parameters
    ----------
    mesh : rest mesh.
    anchors : (k,) anchored node indices: all three DOFs fixed (the common case).
    material : full FEM's material model and the shipped net's, a
        `nnwarp.fem.materials.MATERIAL_NAMES` name.
    young : Young's modulus (Pa), > 0.
    poisson : Poisson's ratio, in (-1, 0.5).
    density : mass density (kg/m^3), > 0, at most `nnwarp.fem.materials.MAX_DENSITY`.
    fixed_dofs : (j,) further fixed DOFs ``3 * node + component`` (component 0, 1, 2 for
        x, y, z): per-component constraints such as a symmetry plane (u_x = 0 on x = 0),
        a sliding support or plane strain (`nnwarp.mesh.anchors.component_dofs` makes
        them from nodes and ``"xz"``-style components). Normalized on construction: a
        node whose three DOFs are listed joins ``anchors``, so afterwards ``anchors`` are
        all fully fixed nodes and ``fixed_dofs`` (sorted, unique) only those of
        partially fixed ones. Default none.
    prescribed : `nnwarp.sim.prescribed.Prescribed` motions of some nodes' components
        (a pulled or twisted end): those DOFs are fixed (they join ``anchors`` or
        ``fixed_dofs``) and held at the motion's values of each step's time, in a
        static solve at its final values. Default none.

    Raises
    ------
    ParameterError
        On a value out of range or an anchor or DOF that is not one of the mesh; the
        message names the parameter.
    """

    mesh: TetMesh
    anchors: np.ndarray
    material: str = MATERIAL
    young: float = YOUNG
    poisson: float = POISSON
    density: float = DENSITY
    fixed_dofs: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    prescribed: tuple[Prescribed, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.mesh, TetMesh):
            raise ParameterError(f"mesh must be a TetMesh (nnwarp.mesh.load), got {self.mesh!r}")
        for name in ("young", "poisson", "density"):
            object.__setattr__(self, name, real_number(getattr(self, name), name))
        self.constitutive()  # names a bad material, E or nu
        check_density(self.density)  # > 0, and 1e300 overflowed gravity's forces
        anchors = np.asarray(self.anchors)
        if anchors.ndim != 1 or (anchors.size and not np.issubdtype(anchors.dtype, np.integer)):
            raise ParameterError(f"anchors must be a 1-D array of node indices, got {anchors!r}")
        bad = anchors[(anchors < 0) | (anchors >= self.mesh.n_nodes)]
        if bad.size:
            raise ParameterError(
                f"anchor {int(bad[0])} is not a node of {self.mesh.name}"
                f" ({self.mesh.n_nodes} nodes)"
            )
        dofs = np.asarray(self.fixed_dofs)
        if dofs.ndim != 1 or (dofs.size and not np.issubdtype(dofs.dtype, np.integer)):
            raise ParameterError(
                f"fixed_dofs must be a 1-D array of DOF indices 3*node+component, got {dofs!r}"
            )
        n3 = 3 * self.mesh.n_nodes
        bad = dofs[(dofs < 0) | (dofs >= n3)]
        if bad.size:
            raise ParameterError(
                f"fixed DOF {int(bad[0])} is not a DOF of {self.mesh.name}"
                f" ({self.mesh.n_nodes} nodes, DOFs 0..{n3 - 1})"
            )
        moving = PrescribedDisplacements(self.mesh.X, self.prescribed)
        object.__setattr__(self, "prescribed", tuple(self.prescribed))
        object.__setattr__(self, "_moving", moving if len(moving) else None)
        fixed = np.zeros((self.mesh.n_nodes, 3), dtype=bool)
        fixed.reshape(-1)[dofs.astype(np.int64)] = True
        fixed.reshape(-1)[moving.dofs] = True
        whole = fixed.all(axis=1)
        if dofs.size and whole.any():  # nodes fixed in x, y and z are anchors
            anchors = np.union1d(anchors.astype(np.int64), np.flatnonzero(whole))
        fixed[anchors.astype(np.int64)] = False
        object.__setattr__(self, "anchors", anchors.astype(np.int64))
        object.__setattr__(self, "fixed_dofs", np.flatnonzero(fixed.reshape(-1)))

    @property
    def moving(self) -> PrescribedDisplacements | None:
        """The prescribed DOFs and their values in time (`prescribed`), None if none."""
        return self._moving

    @property
    def constrained(self) -> bool:
        """Whether some node is fixed in only some of its components."""
        return bool(self.fixed_dofs.size)

    def constitutive(self) -> Material:
        """The material model with this body's E and nu (`fem.materials.material_by_name`)."""
        return material_by_name(self.material, self.young, self.poisson)

    def elastic_body(self, project_hessian: bool = False) -> ElasticBody:
        """The body under its own (nonlinear) material: energy, forces and tangent."""
        material = self.constitutive()
        return ElasticBody(
            self.mesh, material, self.anchors, self.density, project_hessian, self.fixed_dofs
        )

    def elastic(self) -> dict[str, Any]:
        """``young``, ``poisson``, ``density`` and ``fixed_dofs`` (and ``prescribed``, the
        `moving` DOFs, when some move): the linear simulators' keyword arguments besides
        the mesh and anchors."""
        out = {
            "young": self.young,
            "poisson": self.poisson,
            "density": self.density,
            "fixed_dofs": self.fixed_dofs,
        }
        if self.moving is not None:
            out["prescribed"] = self.moving
        return out


@dataclass(frozen=True)
class Stepping:
    """How the body moves in time: integrator, time step and Rayleigh damping.

    Parameters
    ----------
    integrator : "implicit-euler" or "newmark".
    dt : time step (s), > 0.
    rayleigh : (alpha, beta) of C = alpha M + beta K, both >= 0.
    damping : the K of full and co-rotational FEM's damping: "rest" (K0, as every
        other method) or "tangent" (the step's tangent stiffness).
    """

    integrator: str = INTEGRATOR
    dt: float = DT
    rayleigh: tuple[float, float] = RAYLEIGH
    damping: str = DAMPING

    def __post_init__(self) -> None:
        dt = real_number(self.dt, "dt")
        if not (math.isfinite(dt) and 1e-12 <= dt <= 1e12):  # 1 / dt^2 stays finite
            raise ParameterError(f"dt must be a number in [1e-12, 1e12] (seconds), got {self.dt}")
        object.__setattr__(self, "dt", dt)
        self.make_integrator()  # names a bad integrator
        object.__setattr__(self, "rayleigh", check_rayleigh(self.rayleigh))
        check_damping(self.damping)

    def make_integrator(self) -> Integrator:
        """The integrator object with this time step."""
        return integrator_by_name(self.integrator, self.dt)


def check_rayleigh(rayleigh: object) -> tuple[float, float]:
    """(alpha, beta) as floats, both finite and >= 0; ParameterError naming them."""
    if isinstance(rayleigh, str) or np.shape(rayleigh) != (2,):
        raise ParameterError(f"rayleigh must be (alpha, beta), got {rayleigh!r}")
    alpha, beta = (real_number(c, "a Rayleigh coefficient") for c in rayleigh)
    if not (math.isfinite(alpha + beta) and alpha >= 0 and beta >= 0):
        raise ParameterError(f"Rayleigh coefficients must be >= 0, got {rayleigh}")
    return alpha, beta


@dataclass(frozen=True, eq=False)
class Setup:
    """A whole simulation: the body, its stepping and the loads on it.

    Parameters
    ----------
    body : the elastic body.
    stepping : integrator, time step, damping.
    loads : external force fields, summed (`forces`); default gravity.
    """

    body: Body
    stepping: Stepping = Stepping()
    loads: tuple[ForceField, ...] = field(default=(Gravity(GRAVITY),))

    def __post_init__(self) -> None:
        if not isinstance(self.body, Body):
            raise ParameterError(f"body must be a Body, got {type(self.body).__name__}")
        if not isinstance(self.stepping, Stepping):
            raise ParameterError(
                f"stepping must be a Stepping (e.g. Stepping(dt=0.01)), got {self.stepping!r}"
            )
        one = hasattr(self.loads, "nodal_forces") or hasattr(self.loads, "mesh_forces")
        try:  # one load was iterated: TypeError "'Gravity' object is not iterable"
            loads = None if one or isinstance(self.loads, np.ndarray | str) else tuple(self.loads)
        except TypeError:
            loads = None
        if loads is None or not all(
            hasattr(load, "nodal_forces") or hasattr(load, "mesh_forces") for load in loads
        ):
            hint = f"; for one load, loads=({self.loads!r},)" if one else ""
            raise ParameterError(
                "loads must be a tuple of force fields (Gravity, PointForces, ...; "
                f"nnwarp.fem.loads), got {self.loads!r}{hint}"
            )
        object.__setattr__(self, "loads", loads)

    @property
    def mesh(self) -> TetMesh:
        return self.body.mesh

    @property
    def anchors(self) -> np.ndarray:
        return self.body.anchors

    def forces(self) -> np.ndarray:
        """(n,3) external nodal forces of all loads: body fields through the lumped nodal
        volumes, surface loads through the boundary triangles (`fem.loads.load_forces`).

        Gravity without a density of its own takes the body's, so the load and the
        mass agree (f_i = rho V_i g).
        """
        mesh = self.body.mesh
        out = np.zeros((mesh.n_nodes, 3))
        fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
        fixed[self.body.anchors] = True
        fixed.reshape(-1)[self.body.fixed_dofs] = True
        for load in self.loads:
            if isinstance(load, Gravity) and load.density is None:
                load = replace(load, density=self.body.density)
            f = load_forces(load, mesh)
            if np.any(f) and not np.any(f[~fixed]):
                warnings.warn(
                    f"{mesh.name}: the load {type(load).__name__} acts on fixed DOFs only"
                    " (anchored or constrained nodes): it moves nothing",
                    stacklevel=2,
                )
            elif isinstance(load, PointForces) and np.any(f[fixed]):
                # (a body field lands partly on the supports by nature; a point force is
                # aimed: PointForces([0, 54]) with node 54 anchored applied half, unsaid)
                nodes = np.flatnonzero((f * fixed).any(axis=1))
                warnings.warn(
                    f"{mesh.name}: point forces on {nodes.size} fixed node(s) (first: node"
                    f" {int(nodes[0])}) act on fixed DOFs and move nothing; the others apply",
                    stacklevel=2,
                )
            out += f
        return out

    def linear_model(self, backend: str | None = None) -> dict[str, Any]:
        """The keyword arguments of the linear model every linear-based simulator takes
        (`nnwarp.sim.linear.LinearSimulator` and those built on it): young, poisson,
        density, fixed_dofs, integrator, rayleigh, backend."""
        stepping = self.stepping
        return dict(
            **self.body.elastic(),
            integrator=stepping.make_integrator(),
            rayleigh=stepping.rayleigh,
            backend=backend,
        )

    def summed_forces(self) -> np.ndarray | None:
        """(3,) the sum of the nodal `forces`, or None where they cancel (their sum at
        most `CANCELLED` of the sum of their sizes: no load, a couple, a pressure on a
        closed surface), so that they give no direction."""
        with warnings.catch_warnings():  # (`forces` warns of loads on fixed DOFs once)
            warnings.simplefilter("ignore")
            f = self.forces()
        total = f.sum(axis=0)
        if np.linalg.norm(total) <= CANCELLED * np.linalg.norm(f, axis=1).sum():
            return None
        return total

    def feature_field(self) -> ForceField:
        """The field whose direction defines NNWarp's static features: the first body
        force field, else the direction of the summed forces (`summed_forces`), else
        (no load, or loads that cancel) gravity; a scene refuses the last
        (`nnwarp.scene.check_anchored`)."""
        for load in self.loads:
            if isinstance(load, Gravity | DirectionalField | CircularField):
                return load
        total = self.summed_forces()
        if total is not None:
            return DirectionalField(tuple(float(c) for c in total))
        return Gravity(GRAVITY)

    def with_loads(self, loads: Sequence[ForceField]) -> Setup:
        """The same body and stepping under other loads."""
        return replace(self, loads=tuple(loads))
