"""The physics check of a simulated pose: its equilibrium residual under the nonlinear
material, and the elements it inverts.

A static pose u under external nodal forces f is in equilibrium when
f - f_int(u) = 0 on the free DOFs, f_int the gradient of the material's elastic energy
Psi. A time step from (u0, v0, a0) to u1 is exact when u1 minimizes the integrator's
incremental potential (`nnwarp.sim.integrators`)

    Phi(u) = 1/2 u^T A u - b^T u + Psi(u) - f^T u,   A = c_M M + c_C C,

so its residual is r = -grad Phi(u1) = f + b - A u1 - f_int(u1): external force minus
the elastic, inertial and damping forces. The check reports ||r|| / ||f|| (free DOFs;
where f = 0, e.g. free vibration, the scale is ||f_int(u1)|| + ||A u1 - b||, the
forces that should balance; with prescribed displacements the moving supports'
reactions, the elastic forces on their DOFs, are added to ||f||), each node's |r_i|,
and the number of elements with J = det F below `INVERSION_J` (inverted or nearly so).

The damping C = alpha M + beta K is the set-up's model (`nnwarp.sim.setup.Stepping`):
with the rest stiffness K0 (``damping="rest"``), or the step's PSD-projected tangent
K(u0) at its start (``"tangent"``, as full FEM's), assembled once per checked step.

Every simulator is checked against the same material: NNWarp's linear engine, the
warping baselines and co-rotational FEM against the nonlinear material they stand in
for, so the check needs no reference solution. It costs one elastic force evaluation,
O(elements): the compiled pass of `nnwarp.fem.fused` for a Neo-Hookean body when numba
is installed (7 ms on the dragon), else numpy (about 25 ms).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.fem import fused
from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.materials import Material, NeoHookean
from nnwarp.sim.linear import Dynamics, check_forces
from nnwarp.sim.prescribed import PrescribedDisplacements
from nnwarp.sim.setup import DAMPING, Setup, check_damping
from nnwarp.sim.state import State
from nnwarp.sim.warped_dynamics import WarpedDynamics

__all__ = ["INVERSION_J", "RESOLVED", "PhysicsCheck", "Residual", "physics_check"]

INVERSION_J = 0.1
"""Elements with det F below this are counted as inverted (or nearly inverted)."""

RESOLVED = 10.0
"""A residual is resolved when it is above this many times its round-off floor
(`Residual.floor`)."""

BLIND = 1e-6
"""A round-off floor at or above this leaves the check blind (a load too small beside the
stiffness); below it, a residual at the floor is an equilibrium to round-off."""


def unresolved_reading(floor: float, what: str = "pose") -> str:
    """What a residual at its round-off ``floor`` says, for a message: that the load is
    too small for the check to tell anything (a floor of `BLIND` or more), or that the
    ``what`` is in equilibrium to round-off (a linear beam's exact linear pose, floor
    2.9e-12, was said to be a load too small)."""
    if floor >= BLIND:
        return (
            f"the load is too small beside the stiffness for the check to tell anything of"
            f" the {what}"
        )
    return f"the {what} is in equilibrium to the round-off"


@dataclass(frozen=True)
class Residual:
    """The physics check of one pose.

    Attributes
    ----------
    relative : ||r|| / scale, the relative equilibrium residual.
    norm : ||r|| over the free DOFs.
    scale : the force norm it is relative to (see the module docstring).
    nodal : (n,) |r_i| per node (zero at anchors).
    inverted : number of elements with det F < `INVERSION_J`.
    min_j : the smallest det F.
    floor : the relative residual the material's round-off alone leaves
        (`ElasticBody.force_round_off` / scale): a residual near it says nothing of the
        pose (a load far too small for the stiffness: a linear beam at E = 1e20 under
        gravity read 3.8e3 at every frame).
    """

    relative: float
    norm: float
    scale: float
    nodal: np.ndarray
    inverted: int
    min_j: float
    floor: float = 0.0

    @property
    def resolved(self) -> bool:
        """Whether the residual is above its round-off floor (`RESOLVED` x ``floor``)."""
        return self.relative > RESOLVED * self.floor

    def as_dict(self) -> dict[str, float | int]:
        """The scalars, for JSON."""
        return {
            "relative_residual": self.relative,
            "residual_norm": self.norm,
            "inverted": self.inverted,
            "min_j": self.min_j,
            "residual_floor": self.floor,
            "residual_resolved": self.resolved,
        }


class PhysicsCheck:
    """Residuals of static poses and time steps under one material's physics.

    Parameters
    ----------
    dynamics : a `Dynamics` whose body carries the material to check against, with the
        mass, damping and integrator of the simulation (e.g. built by `for_body`).
    damping : the stiffness of the Rayleigh damping, "rest" (K0) or "tangent" (the
        projected tangent at each step's start; `nnwarp.sim.setup.DAMPING_MODELS`).

    Attributes
    ----------
    body : the elastic body (mesh, anchors, material).
    inertia : (f,f) A = c_M M + c_C C of the rest damping (a "tangent" check's steps
        take theirs from `step_terms`).
    """

    def __init__(self, dynamics: Dynamics, damping: str = DAMPING) -> None:
        self.dynamics = dynamics
        self.damping = check_damping(damping)
        self.body: ElasticBody = dynamics.body
        self.fused = isinstance(self.body.material, NeoHookean) and fused.available()
        self.inertia = dynamics.inertia_matrix()

    @classmethod
    def for_body(
        cls,
        body: ElasticBody,
        integrator: object | None = None,
        rayleigh: tuple[float, float] = (0.0, 0.0),
        lumped_mass: bool = True,
        prescribed: PrescribedDisplacements | None = None,
        damping: str = DAMPING,
    ) -> PhysicsCheck:
        """A check of a body (its material) under an integrator and Rayleigh damping
        (its stiffness ``damping``), with its moving DOFs (`nnwarp.sim.prescribed`) if
        some move."""
        return cls(Dynamics(body, integrator, rayleigh, lumped_mass, prescribed), damping)

    def step_terms(self, before: State) -> tuple[object, np.ndarray]:
        """(A, b) of the step from `before`: the (f,f) matrix A = c_M M + c_C C and the
        (f,) inertial right-hand side b (its u, v, acc; the prescribed DOFs' coupling
        included), with this check's damping model."""
        d = self.dynamics
        u0, v0, a0 = d.free_state(before)
        A, C = self.inertia, d.C_op
        if self.damping == "tangent":
            C, A = d.damped_inertia(self.body.stiffness(before.u, project=True))
        b = d.integrator.inertial_rhs(d.M_op, C, u0, v0, a0)
        if d.prescribed is not None:
            b += d.coupling(before, stiffness=False)
        return A, b

    def _check(
        self,
        u: np.ndarray,
        forces: np.ndarray,
        before: State | None,
        exclude: np.ndarray | None = None,
    ) -> Residual:
        n = self.body.mesh.n_nodes
        f_full = check_forces(forces, n)
        u = np.asarray(u, dtype=np.float64)
        if u.shape != (n, 3):
            raise ParameterError(f"displacement must have shape ({n}, 3), got {u.shape}")
        asm = self.body.assembler
        if self.fused:  # one compiled pass gives the forces and every det F
            J = np.empty(self.body.mesh.n_tets)
            _, forces = fused.neo_hookean_energy_forces(
                u, self.body.mesh.tets, self.body.grads, self.body.volumes, self.body.material, J
            )
        else:
            J = np.linalg.det(self.body.deformation_gradients(u))
            forces = self.body.internal_forces(u)
        f = asm.restrict(f_full)
        f_int = asm.restrict(forces)
        r = f - f_int
        balance = np.linalg.norm(f_int)
        if before is not None:
            x = asm.restrict(u)
            A, b = self.step_terms(before)
            dyn = A @ x - b
            r -= dyn
            balance += np.linalg.norm(dyn)
        if exclude is not None and len(exclude):  # forces the check does not model act there
            r[np.isin(asm.free_dofs // 3, np.asarray(exclude, dtype=np.int64))] = 0.0
        norm = float(np.linalg.norm(r))
        scale = float(np.linalg.norm(f))
        moving = self.dynamics.prescribed
        if moving is not None:  # the moving supports load the body too: their reactions
            scale += float(np.linalg.norm(forces.reshape(-1)[moving.dofs]))
        if scale == 0.0:
            scale = float(balance)
        relative = norm / scale if scale > 0.0 else (0.0 if norm == 0.0 else np.inf)
        nodal = np.linalg.norm(asm.expand(r), axis=1)
        return Residual(
            relative=float(relative),
            norm=norm,
            scale=scale,
            nodal=nodal,
            inverted=int(np.count_nonzero(J < INVERSION_J)),
            min_j=float(J.min()) if len(J) else 1.0,
            floor=self.body.force_round_off / scale if scale > 0.0 else 0.0,
        )

    def static(self, u: np.ndarray, forces: np.ndarray) -> Residual:
        """Check a static pose u (n,3) under external nodal forces (n,3)."""
        return self._check(u, forces, None)

    def step(
        self,
        before: State,
        u: np.ndarray,
        forces: np.ndarray,
        exclude: np.ndarray | None = None,
    ) -> Residual:
        """Check the step from state `before` to displacement u (n,3) under forces (n,3),
        inertia and damping included; the residual of the nodes ``exclude`` (k,) is left
        out (e.g. the nodes a contact response held, whose contact forces the check does
        not know)."""
        return self._check(u, forces, before, exclude)


def physics_check(sim: object, material: Material) -> PhysicsCheck:
    """The physics check of a simulator's set-up (mesh, anchors, density, integrator,
    Rayleigh coefficients and the stiffness they damp with, mass lumping) against a
    material.

    Works for every simulator built on `Dynamics` (linear, full FEM, co-rotational FEM)
    or on `WarpedDynamics` (NNWarp, modal and rotation-strain warping), whose linear
    engine carries the set-up. The damping is the Rayleigh damping of the simulator's
    ``damping`` attribute ("rest" or "tangent", full and co-rotational FEM's and
    NNWarp's), the rest stiffness K0 for one without it.

    Parameters
    ----------
    sim : the simulator.
    material : the material to check against (e.g. the Neo-Hookean material NNWarp's net
        was trained for, or `fem.materials.material_by_name`).
    """
    dynamics = sim.linear if isinstance(sim, WarpedDynamics) else sim
    if not isinstance(dynamics, Dynamics):
        raise ParameterError(
            f"the physics check needs a simulator built on Dynamics or WarpedDynamics, got"
            f" {type(sim).__name__}"
        )
    body = dynamics.body.with_material(material, project_hessian=False)
    return PhysicsCheck.for_body(
        body,
        dynamics.integrator,
        dynamics.rayleigh,
        dynamics.lumped_mass,
        dynamics.prescribed,
        getattr(sim, "damping", DAMPING),
    )


def setup_check(setup: Setup, lumped_mass: bool = True) -> PhysicsCheck:
    """The physics check of a set-up against its body's own material: what every method
    built from it (`nnwarp.sim.registry.build`) is measured by, whatever its kind."""
    elastic = setup.body.elastic_body()
    stepping = setup.stepping
    return PhysicsCheck.for_body(
        elastic,
        stepping.make_integrator(),
        stepping.rayleigh,
        lumped_mass,
        setup.body.moving,
        stepping.damping,
    )
