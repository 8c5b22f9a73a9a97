"""Geometric warping baselines of NNWarp: modal warping and rotation-strain warping.

Both run plain linear elasticity (one pre-factorized solve per step, no force rotation,
as in the original papers) and warp its displacement a node by node, using the per-node
least-squares displacement gradient G_i of `nnwarp.nn.rotation.GradientOperator`
(Luo et al. 2020, Eq. 6) and its curl w_i (``[w_i]_x = (G_i - G_i^T)/2``).

Modal warping (Choi and Ko 2005, "Modal warping: real-time simulation of large rotational
deformation and manipulation", IEEE TVCG 11(1); Luo et al. 2020, Eq. 4). The linear
displacement a_i is read as a velocity over a unit time whose angular velocity w_i is
ramped from the rest shape; integrating the rotating frame over t in [0, 1] gives

    u_i = W_i a_i,   W_i = int_0^1 exp(t [w_i]_x) dt
        = I + (1 - cos t)/t^2 [w_i]_x + (t - sin t)/t^3 [w_i]_x^2,   t = |w_i|.

Rotation-strain warping (Huang, Tong, Wei and Bao 2011, "Interactive shape interpolation
through controllable dynamic deformation", IEEE TVCG 17(7); Luo et al. 2020, Eq. 5).
Split G_i into its skew part [w_i]_x and symmetric part S_i, read w_i as an Euler
(rotation) vector and form the warped gradient

    Ghat_i = exp([w_i]_x) (S_i + I) - I.

No displacement has this gradient field in general, so u is the least-squares fit
(a Poisson reconstruction): with Ghat_e the mean of a tet's four node gradients and
grad_e u the tet's constant displacement gradient,

    min_u  sum_e V_e |grad_e u - Ghat_e|_F^2,   u fixed at the anchors.

The three displacement components decouple, so the normal equations are one scalar
Laplacian L = sum_e V_e g_e g_e^T (g_e the shape-function gradients) on the free nodes,
factorized once, solved against three right-hand sides per step (`PoissonReconstruction`).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from nnwarp.errors import ParameterError
from nnwarp.fem.assembly import indices
from nnwarp.fem.elements import shape_gradients
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.rotation import GradientOperator, rotations_from_curl, skew
from nnwarp.sim.linear import LinearSimulator
from nnwarp.sim.setup import Setup
from nnwarp.sim.simulator import BuildOptions
from nnwarp.sim.warped_dynamics import WarpedDynamics
from nnwarp.solvers.cholesky import Cholesky

# Below this angle (radians) the modal-warping coefficients use their Taylor series.
MODAL_TAYLOR_ANGLE = 1e-3


def modal_warp_coefficients(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients of ``W = I + b [w]_x + c [w]_x^2``, the integral of ``exp(t [w]_x)``.

    ``b = (1 - cos t)/t^2`` and ``c = (t - sin t)/t^3`` with ``t = |w|``; below
    ``t = 1e-3`` both use their Taylor series through ``t^4`` (truncation below 1e-19),
    which avoids the cancellation of the closed forms.

    Parameters
    ----------
    w : (n,3) rotation vectors (radians).

    Returns
    -------
    b, c : (n,) coefficients.
    """
    w = np.asarray(w, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != 3:
        raise ParameterError(f"rotation vectors w must have shape (n, 3), got {w.shape}")
    t2 = np.einsum("ni,ni->n", w, w)
    t = np.sqrt(t2)
    small = t < MODAL_TAYLOR_ANGLE
    ts = np.where(small, 1.0, t)
    half = np.sin(0.5 * ts) / (0.5 * ts)
    b = np.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, 0.5 * half * half)
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0, (ts - np.sin(ts)) / ts**3)
    return b, c


def modal_warp_matrices(w: np.ndarray) -> np.ndarray:
    """Per-node modal-warping matrices ``W_i = int_0^1 exp(t [w_i]_x) dt`` (Choi, Ko 2005).

    Parameters
    ----------
    w : (n,3) per-node curls (rotation vectors).

    Returns
    -------
    (n,3,3) matrices W_i.
    """
    b, c = modal_warp_coefficients(w)
    K = skew(w)
    W = b[:, None, None] * K + c[:, None, None] * (K @ K)
    W[:, [0, 1, 2], [0, 1, 2]] += 1.0
    return W


def modal_warp(w: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``u_i = W_i a_i`` without forming the matrices.

    Parameters
    ----------
    w : (n,3) per-node curls of a.
    a : (n,3) linear displacements.

    Returns
    -------
    (n,3) warped displacements.
    """
    a = np.asarray(a, dtype=np.float64)
    b, c = modal_warp_coefficients(w)
    if a.shape != w.shape:
        raise ParameterError(f"w and a must have the same shape (n, 3), got {w.shape}, {a.shape}")
    wa = np.cross(w, a)
    return a + b[:, None] * wa + c[:, None] * np.cross(w, wa)


def rotation_strain_gradients(G: np.ndarray) -> np.ndarray:
    """Warped gradients ``exp([w_i]_x) (S_i + I) - I`` (Huang et al. 2011; Luo et al. Eq. 5).

    Parameters
    ----------
    G : (n,3,3) displacement gradients; ``[w_i]_x`` is their skew part, S_i the
        symmetric part.

    Returns
    -------
    (n,3,3) warped displacement gradients.
    """
    G = np.asarray(G, dtype=np.float64)
    if G.ndim != 3 or G.shape[1:] != (3, 3):
        raise ParameterError(f"gradients must have shape (n, 3, 3), got {G.shape}")
    Gt = np.swapaxes(G, 1, 2)
    K = 0.5 * (G - Gt)
    w = np.stack([K[:, 2, 1], K[:, 0, 2], K[:, 1, 0]], axis=1)
    S = 0.5 * (G + Gt)
    S[:, [0, 1, 2], [0, 1, 2]] += 1.0
    out = rotations_from_curl(w) @ S
    out[:, [0, 1, 2], [0, 1, 2]] -= 1.0
    return out


class PoissonReconstruction:
    """Least-squares displacement from a per-node gradient field, anchors fixed.

    Minimizes ``sum_e V_e |grad_e u - Ghat_e|_F^2`` with ``Ghat_e`` the mean of the tet's
    four node gradients. The problem splits into one scalar Laplace problem per
    component; the Laplacian on each component's free nodes is factorized once (once for
    all three when only whole nodes are anchored).

    Parameters
    ----------
    mesh : rest mesh.
    anchors : (k,) node indices whose displacement is prescribed.
    backend : Cholesky backend name, default the best available.
    fixed_dofs : (j,) further prescribed DOFs ``3 * node + component`` (per-component
        constraints, held at zero); every component needs at least one fixed node (else
        it is defined only up to a translation), or none free.

    Attributes
    ----------
    factor_seconds : wall time of the factorization.
    """

    def __init__(
        self,
        mesh: TetMesh,
        anchors: np.ndarray,
        backend: str | None = None,
        fixed_dofs: np.ndarray | None = None,
    ) -> None:
        n = mesh.n_nodes
        anchors = np.unique(indices(anchors, n, f"{mesh.name}: anchor node"))
        fixed = np.zeros((n, 3), dtype=bool)
        fixed[anchors] = True
        if fixed_dofs is not None:
            fixed.reshape(-1)[indices(fixed_dofs, 3 * n, f"{mesh.name}: fixed DOF")] = True
        for c in range(3):
            if not fixed[:, c].any():
                raise ParameterError(
                    f"Poisson reconstruction needs a fixed node in component {'xyz'[c]}"
                    " (an anchor, or a per-component constraint)"
                )
        self.mesh = mesh
        self.anchors = anchors
        self.fixed = fixed
        grads, vol = shape_gradients(mesh.X, mesh.tets)
        self._vg = grads * vol[:, None, None]  # V_e g_ea, (m,4,3)
        Le = np.einsum("mak,mbk->mab", self._vg, grads)
        t = mesh.tets
        rows = np.broadcast_to(t[:, :, None], Le.shape).ravel()
        cols = np.broadcast_to(t[:, None, :], Le.shape).ravel()
        L = sp.csr_matrix((Le.ravel(), (rows, cols)), shape=(n, n))
        L.sum_duplicates()
        # The right-hand side is linear in the node gradients: with Ghat_e the mean of
        # the tet's node gradients, rhs[k, a] = sum_j sum_b C[k, b n + j] Gn[j, a, b],
        # C[k, b n + j] = sum over tets e holding k and j of V_e g_ek[b] / 4.
        vals = np.broadcast_to(self._vg[:, :, None, :] / 4.0, (len(t), 4, 4, 3))
        c_rows = np.broadcast_to(t[:, :, None, None], vals.shape)
        c_cols = np.arange(3)[None, None, None, :] * n + t[:, None, :, None]
        self._rhs_op = sp.csr_matrix(
            (vals.ravel(), (c_rows.ravel(), np.broadcast_to(c_cols, vals.shape).ravel())),
            shape=(n, 3 * n),
        )
        t0 = time.perf_counter()
        # per component: (free nodes, fixed nodes, factor of L_ff or None, L_fa)
        self._parts: list[tuple[np.ndarray, np.ndarray, Cholesky | None, sp.csr_matrix]] = []
        for c in range(3):
            same = next(
                (p for k, p in enumerate(self._parts) if (fixed[:, k] == fixed[:, c]).all()), None
            )
            if same is None:
                free, held = np.flatnonzero(~fixed[:, c]), np.flatnonzero(fixed[:, c])
                L_f = L[free]
                factor = Cholesky(L_f[:, free].tocsc(), backend) if free.size else None
                same = (free, held, factor, L_f[:, held].tocsr())
            self._parts.append(same)
        self.factor_seconds = time.perf_counter() - t0

    def element_gradients(self, node_gradients: np.ndarray) -> np.ndarray:
        """(m,3,3) per-tet target gradients: the mean of the tet's node gradients (n,3,3)."""
        return node_gradients[self.mesh.tets].mean(axis=1)

    def reconstruct(
        self, node_gradients: np.ndarray, anchor_values: np.ndarray | None = None
    ) -> np.ndarray:
        """The displacement whose gradient best fits a per-node gradient field.

        Parameters
        ----------
        node_gradients : (n,3,3) target gradients, ``[i, a, b] = d u_a / d X_b``.
        anchor_values : (k,3) displacements of the anchors (in the order of the sorted
            `anchors`), default zero; per-component constraints stay at zero.

        Returns
        -------
        (n,3) displacement.
        """
        n = self.mesh.n_nodes
        Gn = np.asarray(node_gradients, dtype=np.float64)
        if Gn.shape != (n, 3, 3):
            raise ParameterError(f"node gradients must have shape ({n}, 3, 3), got {Gn.shape}")
        rhs = self._rhs_op @ Gn.transpose(2, 0, 1).reshape(3 * n, 3)
        u = np.zeros((n, 3))
        if anchor_values is not None:
            ua = np.asarray(anchor_values, dtype=np.float64)
            if ua.shape != (len(self.anchors), 3):
                raise ParameterError(
                    f"anchor values must have shape ({len(self.anchors)}, 3), got {ua.shape}"
                )
            u[self.anchors] = ua
        if all(p is self._parts[0] for p in self._parts):  # one solve for all three
            free, held, factor, L_fa = self._parts[0]
            if factor is not None:
                u[free] = factor.solve(rhs[free] - L_fa @ u[held])
            return u
        for c, (free, held, factor, L_fa) in enumerate(self._parts):
            if factor is not None:
                u[free, c] = factor.solve(rhs[free, c] - L_fa @ u[held, c])
        return u


class WarpedLinearSimulator(WarpedDynamics):
    """Plain linear dynamics whose displacement is warped each step (shared base class).

    State handling and the step are those of `nnwarp.sim.warped_dynamics.WarpedDynamics`; the
    linear simulator rotates no forces (as in the warping papers). Subclasses implement
    `warp`.

    Parameters
    ----------
    mesh : rest mesh.
    anchors : (k,) anchored node indices.
    linear : `LinearSimulator`'s arguments (young, poisson, density, integrator,
        rayleigh, lumped_mass, backend) for the linear step that is warped.

    Attributes
    ----------
    timings : accumulated seconds of "solve" (linear step) and "warp" over `steps` steps.
    """

    def __init__(self, mesh: TetMesh, anchors: np.ndarray, *args: Any, **linear: Any) -> None:
        self.linear = LinearSimulator(mesh, anchors, *args, **linear)
        super().__init__(self.linear)
        self.gradient = GradientOperator.from_mesh(mesh)


class ModalWarpingSimulator(WarpedLinearSimulator):
    """Linear dynamics warped by modal warping, ``u_i = W_i a_i`` (Choi and Ko 2005).

    Parameters are those of `WarpedLinearSimulator`.
    """

    def warp(self, a: np.ndarray) -> np.ndarray:
        """(n,3) ``W_i a_i`` with W_i from the curl of a (n,3); the fixed DOFs (anchors
        and per-component constraints) keep a's values: zero, or a prescribed motion's."""
        u = modal_warp(self.gradient.curl(a), a)
        u[self.anchors] = a[self.anchors]  # zero, or a prescribed motion
        u.reshape(-1)[self.partial_dofs] = a.reshape(-1)[self.partial_dofs]
        return u


class RotationStrainWarpingSimulator(WarpedLinearSimulator):
    """Linear dynamics warped by rotation-strain warping (Huang et al. 2011).

    Each step: node gradients of a, warped gradients ``exp([w]_x)(S + I) - I``, then the
    pre-factorized Poisson reconstruction with the anchors fixed at zero. Parameters are
    those of `WarpedLinearSimulator`, without a prescribed motion (the reconstruction
    holds the fixed DOFs at zero: refused, ParameterError).

    The per-node gradients are least-squares fits averaged back into each tet
    (`PoissonReconstruction.element_gradients`), a smoothed field that is not the tet's
    own gradient, so even without rotation the reconstruction is not ``a``: at small
    deformation this baseline stays off linear elasticity by a fixed, mesh-dependent
    share, 0.48 % on the 12 x 2 x 2 beam and 0.16 % on the 24 x 4 x 4 one (every other
    method's difference shrinks with the load, to 1e-6-2e-5). Its errors in the
    comparisons hold that bias.

    Attributes
    ----------
    poisson_solver : the `PoissonReconstruction` (its own factorization).
    """

    def __init__(self, mesh: TetMesh, anchors: np.ndarray, *args: Any, **kwargs: Any):
        super().__init__(mesh, anchors, *args, **kwargs)  # type: ignore[arg-type]
        if self.linear.prescribed is not None:  # the registry refuses it too
            raise ParameterError(
                "the rotation-strain warping simulator does not move prescribed nodes (its"
                " reconstruction held them at zero); use linear, modal, nnwarp or full FEM"
                " for prescribed motion"
            )
        self.poisson_solver = PoissonReconstruction(
            mesh, anchors, self.linear.backend, kwargs.get("fixed_dofs")
        )

    def warp(self, a: np.ndarray) -> np.ndarray:
        """(n,3) reconstruction of the rotation-strain warped gradients of a (n,3)."""
        return self.poisson_solver.reconstruct(
            rotation_strain_gradients(self.gradient.gradients(a))
        )


def build_modal(setup: Setup, options: BuildOptions) -> ModalWarpingSimulator:
    """The "modal" method of `nnwarp.sim.registry` (Choi and Ko 2005)."""
    return ModalWarpingSimulator(setup.mesh, setup.anchors, **setup.linear_model(options.backend))


def build_rotation_strain(setup: Setup, options: BuildOptions) -> RotationStrainWarpingSimulator:
    """The "rotation-strain" method of `nnwarp.sim.registry` (Huang et al. 2011)."""
    return RotationStrainWarpingSimulator(
        setup.mesh, setup.anchors, **setup.linear_model(options.backend)
    )
