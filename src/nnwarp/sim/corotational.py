"""Co-rotational linear FEM (element-wise stiffness warping), a NNWarp baseline.

Stiffness warping (Mueller, Dorsey, McMillan, Jagnow and Cutler 2002, "Stable real-time
deformations", SCA) rotates the linear stiffness into each part's current frame; the
element-wise form used here is that of Mueller and Gross 2004 ("Interactive virtual
materials", GI). For tet e with rest stiffness K_e (12 x 12, linear elasticity), rest
positions X_e and current positions x_e = X_e + u_e, the rotation R_e is the rotational
factor of the polar decomposition of F_e = I + grad u_e, and with the block-diagonal
Rb_e = diag(R_e, R_e, R_e, R_e)

    f_e(x) = Rb_e K_e (Rb_e^T x_e - X_e) = K'_e x_e - f0_e,
    K'_e = Rb_e K_e Rb_e^T,   f0_e = Rb_e K_e X_e.

With the rotations frozen at the start of a step, f_int is affine in u with slope
K' = sum_e K'_e, and one implicit-Euler (or Newmark) step is the linear solve

    (c_M M + c_C C + K') u1 = f_ext + b - f_int(u0) + K' u0,

whose matrix changes every step: it is refactorized each step (numeric factorization
only; the symbolic analysis of the fixed pattern is kept). That per-step factorization
is this method's cost against NNWarp's single factorization. Damping uses the rest
stiffness, C = alpha M + beta K0, as the other simulators, or (``damping="tangent"``) the
step's warped stiffness K'.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.sparse as sp

from nnwarp.errors import ParameterError
from nnwarp.fem.elements import element_hessians
from nnwarp.fem.materials import Corotational
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.sim.full import solve_static
from nnwarp.sim.linear import Dynamics, check_forces, linear_body
from nnwarp.sim.setup import Setup, check_damping
from nnwarp.sim.simulator import BuildOptions
from nnwarp.sim.state import State, check_state
from nnwarp.solvers.cholesky import Cholesky


def polar_rotations(F: np.ndarray) -> np.ndarray:
    """Rotational factors R of the polar decompositions F = R S (batched).

    Computed from the SVD F = U diag(s) V^T as R = U V^T, with the last singular
    direction flipped where det F < 0 so that R stays a proper rotation (inverted
    elements then get the nearest rotation, not a reflection).

    Parameters
    ----------
    F : (m,3,3) deformation gradients.

    Returns
    -------
    (m,3,3) rotations, det R = +1.
    """
    U, _, Vt = np.linalg.svd(np.asarray(F, dtype=np.float64))
    R = U @ Vt
    neg = np.linalg.det(R) < 0.0
    if np.any(neg):
        U = U.copy()
        U[neg, :, 2] *= -1.0
        R[neg] = U[neg] @ Vt[neg]
    return R


class CorotationalLinearSimulator(Dynamics):
    """Co-rotational linear elasticity with per-element rotations, refactorized each step.

    Parameters
    ----------
    mesh : rest mesh.
    anchors : (k,) anchored node indices.
    backend : Cholesky backend name, default the best available.
    damping : stiffness in the Rayleigh damping, "rest" (K0, default) or "tangent" (the
        step's warped stiffness sum_e Rb_e K_e Rb_e^T, which turns with the body, the
        counterpart of `FullSimulator`'s "tangent").
    options : the linear material's young (Pa), poisson and density (kg/m^3), and the
        per-component constraints fixed_dofs (`nnwarp.sim.linear.linear_body`), and
        `nnwarp.sim.linear.Dynamics`'s integrator, rayleigh and lumped_mass.

    Attributes
    ----------
    Ke : (m,12,12) rest element stiffness matrices.
    timings : accumulated seconds of "rotations" (polar decompositions, warped element
        matrices and forces, assembly), "factorization" and "solve" over `steps` steps.
    progress : called with a line of text per load step and Newton iteration of
        `static_solve`; None (default): silent.
    """

    progress: Callable[[str], None] | None = None

    def __init__(
        self,
        mesh: TetMesh,
        anchors: np.ndarray,
        *,
        backend: str | None = None,
        damping: str = "rest",
        **options: Any,
    ) -> None:
        self.damping = check_damping(damping)
        elastic = {
            k: options.pop(k) for k in ("young", "poisson", "density", "fixed_dofs") if k in options
        }
        body = linear_body(mesh, anchors, **elastic)
        dynamics = options
        material = body.material
        super().__init__(body, **dynamics)
        if self.prescribed is not None:  # its step has no coupling term (registry refuses)
            raise ParameterError(
                "the co-rotational simulator does not move prescribed nodes (their motion"
                " was ignored); use linear or full FEM for prescribed motion"
            )
        m = mesh.n_tets
        dP = material.dpk1(np.broadcast_to(np.eye(3), (m, 3, 3)).copy())
        self.Ke = element_hessians(body.grads, body.volumes, dP, body.B)
        self._Xe = mesh.X[mesh.tets].reshape(m, 12)
        self.inertia = self.inertia_matrix()
        self.backend_name = backend
        self.factor: Cholesky | None = None
        self.timings = {"rotations": 0.0, "factorization": 0.0, "solve": 0.0}
        self.steps = 0

    def element_rotations(self, u: np.ndarray) -> np.ndarray:
        """(m,3,3) per-tet rotations of the polar decomposition of F(u), u (n,3)."""
        return polar_rotations(self.body.deformation_gradients(u))

    def warped(self, u: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
        """Warped stiffness on the free DOFs and the internal forces at u.

        Parameters
        ----------
        u : (n,3) displacement whose element rotations are used.

        Returns
        -------
        K : (f,f) assembled ``sum_e Rb_e K_e Rb_e^T``.
        f_int : (n,3) internal forces ``sum_e Rb_e K_e (Rb_e^T x_e - X_e)``.
        """
        R = self.element_rotations(u)
        m = len(R)
        Rb = np.zeros((m, 4, 3, 4, 3))
        for a in range(4):
            Rb[:, a, :, a, :] = R
        Rb = Rb.reshape(m, 12, 12)
        RK = Rb @ self.Ke
        Kw = RK @ Rb.transpose(0, 2, 1)
        x = self._Xe + u[self.mesh.tets].reshape(m, 12)
        local = np.einsum("mji,mj->mi", Rb, x) - self._Xe  # Rb^T x - X
        fe = np.einsum("mij,mj->mi", RK, local).reshape(m, 4, 3)
        return self.assembler.matrix(Kw), self.assembler.vector(fe)

    def internal_forces(self, u: np.ndarray) -> np.ndarray:
        """(n,3) co-rotational internal forces at u (rotations taken at u)."""
        return self.warped(u)[1]

    def damping_operator(self, u: np.ndarray) -> sp.spmatrix:
        """(f,f) the damping of a step from u (n,3), as `step` has it: alpha M + beta K0
        ("rest"), or alpha M + beta K'(u) with the warped stiffness at u ("tangent")."""
        if self.damping == "rest":
            return self.C_op
        return self.damped_inertia(self.warped(u)[0])[0]

    def step(self, state: State, forces: np.ndarray) -> State:
        """Advance one step under external nodal forces (n,3)."""
        f = check_forces(forces, self.mesh.n_nodes)
        check_state(state, self.mesh.n_nodes)
        asm = self.assembler
        t0 = time.perf_counter()
        K, f_int = self.warped(state.u)
        u0, v0, a0 = self.free_state(state)
        C, inertia = self.C_op, self.inertia
        if self.damping == "tangent":
            C, inertia = self.damped_inertia(K)
        system = asm.linear_combination([(1.0, inertia), (1.0, K)])
        rhs = (
            asm.restrict(f - f_int)
            + K @ u0
            + self.integrator.inertial_rhs(self.M_op, C, u0, v0, a0)
        )
        t1 = time.perf_counter()
        if self.factor is None:
            self.factor = Cholesky(system.tocsc(), self.backend_name)
        else:
            self.factor.refactor(system.tocsc())
        t2 = time.perf_counter()
        u1 = self.factor.solve(rhs)
        t3 = time.perf_counter()
        self.timings["rotations"] += t1 - t0
        self.timings["factorization"] += t2 - t1
        self.timings["solve"] += t3 - t2
        self.steps += 1
        v1, a1 = self.integrator.update(u0, v0, a0, u1)
        ex = asm.expand
        return State(ex(u1), ex(v1), ex(a1), state.time + self.integrator.dt)

    def static_solve(self, forces: np.ndarray, options: object | None = None) -> np.ndarray:
        """(n,3) co-rotational static equilibrium f_int(u) = f (options: `NewtonOptions`).

        The warped forces sum_e Rb_e K_e (Rb_e^T x_e - X_e) are the gradient of the
        co-rotational hyperelastic energy (`nnwarp.fem.materials`, Rb_e the polar
        rotation), so the equilibrium is found by that material's Newton solve
        (`nnwarp.sim.full.solve_static`), with its tangent and line search; the plain
        stiffness-warping iteration u <- u + K'(u)^-1 (f - f_int(u)) diverges or stalls
        at large bending.
        """

        f = check_forces(forces, self.mesh.n_nodes)
        lin = self.body.material
        body = self.body.with_material(Corotational(lin.mu, lin.lam))
        return solve_static(body, f, options=options, progress=self.progress)[0]

    def potential_energy(self, state: State) -> float:
        """Co-rotated linear energy ``sum_e 1/2 d_e^T K_e d_e``, ``d_e = Rb_e^T x_e - X_e``."""
        R = self.element_rotations(state.u)
        m = len(R)
        x = (self._Xe + state.u[self.mesh.tets].reshape(m, 12)).reshape(m, 4, 3)
        d = (np.einsum("mji,maj->mai", R, x).reshape(m, 12)) - self._Xe
        return 0.5 * float(np.einsum("mi,mij,mj->", d, self.Ke, d))


def build(setup: Setup, options: BuildOptions) -> CorotationalLinearSimulator:
    """The "corotational" method of `nnwarp.sim.registry` (Mueller et al. 2002)."""
    sim = CorotationalLinearSimulator(
        setup.mesh,
        setup.anchors,
        **setup.linear_model(options.backend),
        damping=setup.stepping.damping,
    )
    sim.progress = options.progress
    return sim
