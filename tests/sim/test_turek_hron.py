"""Turek & Hron CSM1: a published large-deformation elastostatics benchmark.

Source: S. Turek, J. Hron, "Proposal for numerical benchmarking of fluid-structure
interaction between an elastic object and laminar incompressible flow", in H.-J. Bungartz,
M. Schaefer (eds.), *Fluid-Structure Interaction*, Lecture Notes in Computational Science
and Engineering 53, Springer 2006, pp. 371-385, Sec. 3.1 (CSM tests) and Table 6 (CSM1).

CSM1: an elastic bar, 0.35 m x 0.02 m, attached to a rigid fixed cylinder of radius 0.05
centred at (0.2, 0.2), its upper and lower faces at y = 0.21 and 0.19 and its free end at
x = 0.6. St. Venant-Kirchhoff, rho_s = 1000 kg/m^3, nu_s = 0.4, mu_s = 0.5e6 Pa, gravity
g = 2 m/s^2 along -y, steady state, two-dimensional (plane strain). Reference displacement
of point A = (0.6, 0.2), the tip centre (Table 6, finest level):
ux = -7.187e-3 m, uy = -66.10e-3 m.

Plane strain on a 3D tet mesh. The bar is a slab one cell thick in z (`box_beam` with
resolution (nx, ny, 1)). Plane strain means u_z = 0 and u independent of z, so the test
removes the z DOFs and ties each front node's (ux, uy) to its back twin: the unknowns are
2 per (x, y) grid column. This is exact, not a penalty: every Kuhn tet has one edge along
z, on which the tied field is constant, so du/dz = 0 and F = diag(F_2D, 1) in every tet;
the slab then is the plane-strain P1 triangle discretization of the bar (each cell's two
triangles split along the same diagonal, each covered by three tets). `ElasticBody` only
fixes whole nodes, so the reduction is a small wrapper around the free-DOF objective
(`PlaneStrain`), solved with `newton_minimize`.

Geometry. The bar meets the cylinder on an arc, x = 0.2 + sqrt(0.05^2 - (y - 0.2)^2),
0.24899 m at the faces and 0.25 m at mid-height. Instead of clamping a rectangle at
x = 0.25, the grid's x coordinates are remapped linearly per row so that the clamped
face follows that arc (orientation-preserving, tets stay valid): the geometry is the
benchmark's own and the clamp is the rigid cylinder. Clamping the rectangle
[0.25, 0.6] x [0.19, 0.21] instead drops a sliver up to 1 mm long at the root and
stiffens the bar: measured here, on the (80, 8) mesh, uy changes by about +0.6 %
(less deflection) and ux by about +1.2 % (see `test_rectangle_simplification_effect`).

Discretization. Linear triangles lock in bending (the error falls like h^2 but starts
large at slenderness 17.5), so the error is shown shrinking over refinements and the
finest default mesh is held to a stated tolerance; see each test for the numbers
measured here.
"""

from __future__ import annotations

import time
from functools import cache

import numpy as np
import pytest
import scipy.sparse as sp

from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.loads import Gravity
from nnwarp.fem.materials import StVK
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.sim.full import IncrementalPotential
from nnwarp.solvers.newton import NewtonOptions, newton_minimize

# Turek & Hron 2006, Sec. 3.1 (parameters) and Table 6 (CSM1, point A).
RHO, NU, MU, G = 1000.0, 0.4, 0.5e6, 2.0
REFERENCE = np.array([-7.187e-3, -66.10e-3])
CYLINDER_CENTRE, CYLINDER_RADIUS = np.array([0.2, 0.2]), 0.05
X_ROOT, X_TIP, Y_LOW, Y_HIGH = 0.25, 0.6, 0.19, 0.21


def csm1_mesh(nx: int, ny: int, arc: bool = True) -> TetMesh:
    """The CSM1 bar as a one-cell-thick slab of nx x ny cells (ny even: A is a node).

    Parameters
    ----------
    nx, ny : cells along the bar and across it.
    arc : remap the root face onto the cylinder arc (the benchmark's geometry); when
        False, the bar is the rectangle [0.25, 0.6] x [0.19, 0.21].

    Returns
    -------
    TetMesh with 2 (nx+1)(ny+1) nodes, z in [0, thickness], thickness one cell length.
    """
    length, height = X_TIP - X_ROOT, Y_HIGH - Y_LOW
    thickness = length / nx
    mesh = box_beam(
        size=(length, height, thickness),
        resolution=(nx, ny, 1),
        center=(0.5 * (X_ROOT + X_TIP), 0.5 * (Y_LOW + Y_HIGH), 0.5 * thickness),
        name=f"csm1_{nx}x{ny}",
    )
    if not arc:
        return mesh
    X = np.array(mesh.X)
    dy = X[:, 1] - CYLINDER_CENTRE[1]
    x_arc = CYLINDER_CENTRE[0] + np.sqrt(CYLINDER_RADIUS**2 - dy**2)
    s = (X[:, 0] - X_ROOT) / length
    X[:, 0] = x_arc + s * (X_TIP - x_arc)
    return TetMesh(X, mesh.tets, name=mesh.name)


class PlaneStrain:
    """An objective over the free DOFs reduced to plane strain: u_z = 0, u(z) constant.

    Every free node is identified with its (x, y) column; the reduced unknowns are
    (ux, uy) per column, x_free = S x_red with S a 0/1 matrix (a column's value goes to
    both of its nodes, z DOFs get 0). Gradient S^T g and Hessian S^T H S; the Hessian is
    assembled on a pattern fixed once (scipy's sparse product would drop entries that
    happen to be zero and change the pattern under Newton's symbolic analysis).

    Parameters
    ----------
    objective : full free-DOF objective (`IncrementalPotential`).
    body : its elastic body (mesh positions, free DOFs).
    """

    def __init__(self, objective: IncrementalPotential, body: ElasticBody) -> None:
        self.objective = objective
        asm = body.assembler
        X = body.mesh.X
        node, axis = np.divmod(asm.free_dofs, 3)
        # a node's column is its (x, y), rounded so the two z layers match exactly
        _, column = np.unique(np.round(X[node, :2], 12), axis=0, return_inverse=True)
        column = column.ravel()
        self.n_columns = int(column.max()) + 1
        self.map = np.where(axis < 2, 2 * column + axis, -1)
        self.n = 2 * self.n_columns
        self._keep = np.flatnonzero(self.map >= 0)
        self._slots: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    def expand(self, x: np.ndarray) -> np.ndarray:
        """(n,) reduced -> (f,) free-DOF vector."""
        out = np.zeros(self.map.size)
        out[self._keep] = x[self.map[self._keep]]
        return out

    def reduce(self, g: np.ndarray) -> np.ndarray:
        """(f,) free-DOF gradient -> (n,) reduced gradient S^T g."""
        return np.bincount(self.map[self._keep], weights=g[self._keep], minlength=self.n)

    def energy(self, x: np.ndarray) -> float:
        return self.objective.energy(self.expand(x))

    def gradient(self, x: np.ndarray) -> np.ndarray:
        return self.reduce(self.objective.gradient(self.expand(x)))

    def energy_gradient(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        e, g = self.objective.energy_gradient(self.expand(x))
        return e, self.reduce(g)

    def hessian(self, x: np.ndarray) -> sp.csr_matrix:
        H = self.objective.hessian(self.expand(x)).tocoo()
        if self._slots is None:
            r, c = self.map[H.row], self.map[H.col]
            keep = np.flatnonzero((r >= 0) & (c >= 0))
            unique, slot = np.unique(r[keep] * self.n + c[keep], return_inverse=True)
            indptr = np.searchsorted(unique // self.n, np.arange(self.n + 1))
            self._slots = (keep, slot.ravel(), (unique % self.n).astype(np.int32), indptr)
        keep, slot, indices, indptr = self._slots
        data = np.bincount(slot, weights=H.data[keep], minlength=indices.size)
        return sp.csr_matrix((data, indices, indptr), shape=(self.n, self.n))


@cache
def solve_csm1(nx: int, ny: int, arc: bool = True) -> tuple[np.ndarray, dict]:
    """Steady CSM1 displacement of point A, (ux, uy) in metres, and solver figures.

    Solved in one load step from rest (Newton with the Wolfe line search converges in
    11-15 iterations here) to a relative residual of 1e-9.
    """
    mesh = csm1_mesh(nx, ny, arc)
    X = mesh.X
    if arc:
        root = np.abs(np.linalg.norm(X[:, :2] - CYLINDER_CENTRE, axis=1) - CYLINDER_RADIUS)
        anchors = np.flatnonzero(root < 1e-9)
    else:
        anchors = np.flatnonzero(X[:, 0] <= X_ROOT + 1e-9)
    body = ElasticBody(mesh, StVK(MU, 2.0 * MU * NU / (1.0 - 2.0 * NU)), anchors, RHO)
    f = Gravity(g=(0.0, -G, 0.0), density=RHO).nodal_forces(X, body.node_volume)
    f_free = body.assembler.restrict(f)
    problem = PlaneStrain(IncrementalPotential(body, f_free), body)
    t0 = time.perf_counter()
    result = newton_minimize(
        problem,
        np.zeros(problem.n),
        force_scale=float(np.linalg.norm(problem.reduce(f_free))),
        options=NewtonOptions(rtol=1e-9),
    )
    u = body.assembler.expand(problem.expand(result.x))
    a = np.flatnonzero(np.all(np.abs(X[:, :2] - [X_TIP, 0.2]) < 1e-9, axis=1))
    assert a.size == 2, "point A must be a grid column (ny even)"
    assert np.abs(u[a, 2]).max() == 0.0 and np.ptp(u[a, :2], axis=0).max() < 1e-15
    info = {"iterations": result.iterations, "seconds": time.perf_counter() - t0}
    return u[a[0], :2], info


def relative_errors(nx: int, ny: int, arc: bool = True) -> np.ndarray:
    """|u_A - reference| / |reference| for (ux, uy)."""
    u, _ = solve_csm1(nx, ny, arc)
    return np.abs(u - REFERENCE) / np.abs(REFERENCE)


# Relative errors (ux, uy) measured here, arc geometry:
#   (40, 4) 52 %, 31 %; (80, 8) 20 %, 10 %; (160, 16) 5.7 %, 2.9 %;
#   (320, 32) 1.5 %, 0.77 %; (640, 64) 0.39 %, 0.20 %  (slope ~ 2 in h for both).
# Solve times on one core: 0.05, 0.3, 1.2, 8, 36 s.
DEFAULT_MESHES = ((40, 4), (80, 8), (160, 16))
SLOW_MESHES = ((320, 32), (640, 64))


def check_convergence(meshes: tuple[tuple[int, int], ...], min_rate: float) -> np.ndarray:
    """Errors (len(meshes), 2), asserted to fall monotonically, like h^min_rate or faster."""
    errors = np.array([relative_errors(nx, ny) for nx, ny in meshes])
    h = np.array([1.0 / nx for nx, _ in meshes])
    assert np.all(np.diff(errors, axis=0) < 0), errors
    for component in (0, 1):
        rate = np.polyfit(np.log(h), np.log(errors[:, component]), 1)[0]
        assert rate > min_rate, (component, rate, errors)
    return errors


@pytest.mark.slow  # over 8 s on 2 cores; `make test-all` runs it
def test_csm1_tip_displacement_converges_to_turek_hron_reference() -> None:
    """Error in (ux, uy) of point A falls over three meshes (log-log slopes 1.60 and 1.75,
    pre-asymptotic; asserted > 1.4; 1.9-2.0 on the slow meshes); on (160, 16) it
    is within 6 % (ux) and 3 % (uy) of Turek & Hron's Table 6 (measured 5.7 %, 2.9 %:
    deterministic, so the margin is small but safe; finer meshes in the slow test)."""
    errors = check_convergence(DEFAULT_MESHES, 1.4)
    assert errors[-1, 0] < 0.06, errors
    assert errors[-1, 1] < 0.03, errors
    u, _ = solve_csm1(*DEFAULT_MESHES[-1])
    assert np.all(u < 0)  # the bar shortens (ux < 0) and sags (uy < 0)


@pytest.mark.slow
def test_csm1_fine_meshes_reach_the_reference() -> None:
    """(320, 32) and (640, 64), about 45 s: errors keep falling like h^2; on (640, 64)
    within 1 % (ux) and 0.5 % (uy) of the reference (measured 0.39 %, 0.20 %)."""
    errors = check_convergence(DEFAULT_MESHES[-1:] + SLOW_MESHES, 1.8)
    assert errors[-1, 0] < 0.01 and errors[-1, 1] < 0.005, errors


def test_rectangle_simplification_effect() -> None:
    """Clamping the rectangle at x = 0.25 instead of the cylinder arc shortens the bar by
    up to 1 mm at its faces and stiffens it: on (160, 16), |uy| drops by 0.85 % and |ux|
    by 1.5 % (measured); asserted between 0.3 % and 3 %, rectangle stiffer."""
    u_arc, _ = solve_csm1(160, 16, True)
    u_rect, _ = solve_csm1(160, 16, False)
    change = (np.abs(u_arc) - np.abs(u_rect)) / np.abs(u_arc)
    assert np.all(change > 0.003), change
    assert np.all(change < 0.03), change


def test_plane_strain_reduction_is_exact() -> None:
    """The tied slab is a 2D field: every tet has F = diag(F_2D, 1) at the solution."""
    mesh = csm1_mesh(20, 2)
    root = np.abs(np.linalg.norm(mesh.X[:, :2] - CYLINDER_CENTRE, axis=1) - CYLINDER_RADIUS)
    body = ElasticBody(
        mesh, StVK(MU, 2.0 * MU * NU / (1.0 - 2.0 * NU)), np.flatnonzero(root < 1e-9)
    )
    problem = PlaneStrain(IncrementalPotential(body, np.zeros(body.assembler.n_free)), body)
    assert problem.n == 2 * 21 * 3 - 2 * 3  # (ux, uy) of every free column
    x = np.random.default_rng(1).normal(scale=1e-3, size=problem.n)
    F = body.deformation_gradients(body.assembler.expand(problem.expand(x)))
    np.testing.assert_allclose(F[:, 2, :], np.broadcast_to([0.0, 0.0, 1.0], (len(F), 3)))
    np.testing.assert_allclose(F[:, :2, 2], 0.0, atol=1e-14)
    # the reduced Hessian is S^T H S
    H = problem.hessian(x).toarray()
    S = np.zeros((problem.map.size, problem.n))
    S[problem._keep, problem.map[problem._keep]] = 1.0
    full = problem.objective.hessian(problem.expand(x)).toarray()
    np.testing.assert_allclose(H, S.T @ full @ S, atol=1e-9 * np.abs(full).max())


@pytest.mark.slow
def test_rectangle_model_bias_on_the_finest_mesh() -> None:
    """On (640, 64) the rectangle model stays 1.0 % (uy) and 1.8 % (ux) off the
    reference (measured) while the arc model is within 0.4 %: that is the bias of the
    simplification, not discretization error."""
    err = relative_errors(640, 64)
    err_rect = relative_errors(640, 64, False)
    assert np.all(err_rect > 2.0 * err), (err_rect, err)
    assert np.all(err_rect < 0.03), err_rect
