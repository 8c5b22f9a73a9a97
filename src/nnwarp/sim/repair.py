"""Local repair of inverted elements: a nonlinear solve on a small region around them.

NNWarp warps each node on its own, so where its net extrapolates (a body far from the
training beam, a large deformation) neighbouring nodes can be moved inconsistently and
elements collapse or invert (det F below the material's extrapolation threshold). Full
FEM of the same problem has no such element. The paper's answer for what the warp
cannot do (Luo et al. 2020, Sec. 6, on contact) is to hand the region over to a regular
nonlinear solve; `repair_inversions` does that for the inverted regions:

1. the region: the nodes of the elements with J < ``j_bad``, grown by ``rings`` rings
   of elements (nodes sharing an element with a region node);
2. every node outside the region is held where the pose has it, and so are the body's
   fixed DOFs;
3. Newton's method (`nnwarp.solvers.newton.newton_minimize`, element Hessians projected
   to positive semi-definite, Teran et al. 2005, so that every step descends) minimizes
   the material's potential ``Psi(u) - f^T u`` over the region's free DOFs, plus an
   optional proximal term ``1/2 sum_d w_d (u_d - u0_d)^2`` (a time step's inertia,
   ``w = M / h^2``, keeps a dynamic frame's repair local in time as well).

A region's solve can stop at its iteration limit with a few elements still below
``j_bad`` (the bunny under gravity at the generalization suite's 25 % level: 159 -> 1
after 30 iterations on 948 nodes); the repair then runs again around what is left, up
to ``rounds`` times while each round leaves fewer (the bunny's: 1 -> 0, 84 nodes).

Only the elements touching a free node enter the sub-problem (the others' energy does
not change), so its cost grows with the region, not the body: a few hundred nodes for
the dragon's inverted spots. The Neo-Hookean energy is continued below its ``j_min``
(`nnwarp.fem.materials.NeoHookean`), so it is finite at the inverted start and the
descent pulls the elements out of it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from nnwarp.errors import ConvergenceError, ParameterError, is_count, is_number
from nnwarp.fem.assembly import ElasticBody
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.solvers.newton import NewtonOptions, newton_minimize

__all__ = ["RepairInfo", "RepairOptions", "repair_inversions"]


@dataclass(frozen=True)
class RepairOptions:
    """Which elements are repaired, over how large a region, how hard.

    Parameters
    ----------
    j_bad : elements with det F below this are repaired (the physics check's 0.1).
    rings : rings of elements the region grows by around them (>= 0).
    max_iter : most Newton iterations of the region's solve.
    rtol : the solve stops once its gradient is this small relative to the region's
        external forces (its internal ones at the start, where it carries none).
    rounds : most repairs in a row: another runs around the elements a round leaves
        below j_bad, as long as each round leaves fewer (>= 1).
    """

    j_bad: float = 0.1
    rings: int = 2
    max_iter: int = 30
    rtol: float = 1e-6
    rounds: int = 3

    @classmethod
    def of(cls, value: RepairOptions | bool | None) -> RepairOptions | None:
        """The options asked for: True (the defaults), False or None (no repair)."""
        if isinstance(value, RepairOptions):
            return value
        if value is True:
            return cls()
        if value is False or value is None:
            return None
        raise ParameterError(f"repair must be True, False or RepairOptions, got {value!r}")

    def __post_init__(self) -> None:
        if not (is_number(self.j_bad) and 0.0 < self.j_bad < 1.0):
            raise ParameterError(f"repair j_bad must lie in (0, 1), got {self.j_bad!r}")
        for name, low in (("rings", 0), ("max_iter", 1), ("rounds", 1)):  # (True was 1)
            value = getattr(self, name)
            if not (is_count(value) and value >= low):
                raise ParameterError(f"repair {name} must be an integer >= {low}, got {value!r}")
        if not (is_number(self.rtol) and self.rtol > 0.0):
            raise ParameterError(f"repair rtol must be a number > 0, got {self.rtol!r}")


@dataclass
class RepairInfo:
    """What one repair did.

    Attributes
    ----------
    inverted_before, inverted_after : elements with J < j_bad before and after.
    nodes : free nodes of the regions, summed over the rounds (0: nothing to repair).
    elements : elements of the sub-problems, summed over the rounds.
    iterations : Newton iterations taken, summed over the rounds.
    converged : whether the last round's solve met its tolerance (else its lowest-energy
        iterate is used).
    applied : whether the solved region replaced the pose's: only when it leaves fewer
        elements below j_bad than it found (a pose broken all over, e.g. a net far
        outside its training, is not mended by a local solve and is returned as it was).
    rounds : region solves whose result was kept.
    seconds : wall time of the repair.
    """

    inverted_before: int
    inverted_after: int
    nodes: int = 0
    elements: int = 0
    iterations: int = 0
    converged: bool = True
    applied: bool = False
    seconds: float = 0.0
    rounds: int = 0


def _incidence(mesh: TetMesh) -> sp.csr_matrix:
    """(n, m) node-element incidence, 1 where the node is a vertex of the element."""
    m = mesh.n_tets
    rows = mesh.tets.ravel()
    cols = np.repeat(np.arange(m), 4)
    return sp.csr_matrix((np.ones(4 * m), (rows, cols)), shape=(mesh.n_nodes, m))


def _region(mesh: TetMesh, bad: np.ndarray, rings: int) -> np.ndarray:
    """(n,) bool: the nodes of the elements flagged in bad (m,) bool, grown by rings."""
    N = _incidence(mesh)
    nodes = np.asarray(N @ bad.astype(np.float64)).ravel() > 0
    for _ in range(rings):
        touched = np.asarray(N.T @ nodes.astype(np.float64)).ravel() > 0
        nodes = np.asarray(N @ touched.astype(np.float64)).ravel() > 0
    return nodes


class _RegionObjective:
    """The potential over the region's free DOFs, as `newton_minimize` wants it; keeps
    the lowest-energy point it evaluated."""

    def __init__(
        self, body: ElasticBody, u0: np.ndarray, forces: np.ndarray, weights: np.ndarray
    ) -> None:
        self.body, self.u0, self.weights = body, u0, weights
        self.f = body.assembler.restrict(forces)
        self.best = (np.inf, None)

    def pose(self, x: np.ndarray) -> np.ndarray:
        return self.u0 + self.body.assembler.expand(x)

    def energy_gradient(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        e, g = self.body.energy_and_forces(self.pose(x))
        w = self.weights
        e = float(e) - float(self.f @ x) + 0.5 * float(x @ (w * x))
        if e < self.best[0]:
            self.best = (e, x.copy())
        return e, self.body.assembler.restrict(g) - self.f + w * x

    def energy(self, x: np.ndarray) -> float:
        return self.energy_gradient(x)[0]

    def gradient(self, x: np.ndarray) -> np.ndarray:
        return self.energy_gradient(x)[1]

    def hessian(self, x: np.ndarray) -> sp.csr_matrix:
        H = self.body.stiffness(self.pose(x), project=True).tocsr()
        if self.weights.any():  # onto the stored diagonal: the pattern stays the same
            H.setdiag(H.diagonal() + self.weights)
        return H


def repair_inversions(
    body: ElasticBody,
    u: np.ndarray,
    forces: np.ndarray,
    options: RepairOptions = RepairOptions(),  # noqa: B008 - frozen, hence safe to share
    proximal: np.ndarray | None = None,
) -> tuple[np.ndarray, RepairInfo]:
    """Repair the inverted elements of a pose by a nonlinear solve around them.

    Parameters
    ----------
    body : the body with the material to solve with (its anchors and fixed DOFs stay).
    u : (n,3) the pose to repair (displacements).
    forces : (n,3) external nodal forces.
    options : which elements, how large a region, how many iterations.
    proximal : (n,) or (n,3) weights w of ``1/2 sum w (u - u0)^2`` (e.g. the lumped
        mass over dt^2 in a time step); None: a static repair.

    Returns
    -------
    (n,3) repaired pose (a copy of u where nothing is inverted, or where the solve does
    not reduce the inverted elements: see `RepairInfo.applied`) and a `RepairInfo`.

    Raises
    ------
    ParameterError
        On arrays of the wrong shape or non-finite values.
    """
    t0 = time.perf_counter()
    mesh = body.mesh
    n = mesh.n_nodes
    u = np.array(u, dtype=np.float64)
    forces = np.asarray(forces, dtype=np.float64)
    for name, a in (("pose u", u), ("forces", forces)):
        if a.shape != (n, 3):
            raise ParameterError(f"{name} must have shape ({n}, 3), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ParameterError(f"{name} has values that are not finite")
    w_full = np.zeros((n, 3))
    if proximal is not None:
        p = np.asarray(proximal, dtype=np.float64)
        p = p[:, None] if p.shape == (n,) else p
        if p.shape not in ((n, 1), (n, 3)) or not np.all(np.isfinite(p)) or p.min() < 0:
            raise ParameterError(
                f"proximal weights must be (n,) or (n,3), finite and >= 0, got {p.shape}"
            )
        w_full = np.broadcast_to(p, (n, 3)).copy()
    bad = np.linalg.det(body.deformation_gradients(u)) < options.j_bad
    info = RepairInfo(int(bad.sum()), int(bad.sum()))
    for _ in range(options.rounds):
        if info.inverted_after == 0:
            break
        out, bad_after, nodes, elements, iterations, converged = _solve_region(
            body, u, forces, options, w_full, bad
        )
        after = int(bad_after.sum())
        if after >= info.inverted_after:  # this round mends nothing: keep the pose
            if info.rounds == 0:
                info.nodes, info.elements, info.iterations = nodes, elements, iterations
                info.converged = converged
            break
        u, bad = out, bad_after
        info.inverted_after = after
        info.nodes += nodes
        info.elements += elements
        info.iterations += iterations
        info.converged = converged
        info.rounds += 1
    info.applied = info.rounds > 0
    info.seconds = time.perf_counter() - t0
    return u, info


def _solve_region(
    body: ElasticBody,
    u: np.ndarray,
    forces: np.ndarray,
    options: RepairOptions,
    w_full: np.ndarray,
    bad: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, int, int, int, bool]:
    """One round of `repair_inversions`: the region around the elements flagged in bad
    (m,) solved with every other node held. Returns the pose (n,3) with the region
    solved, its elements below j_bad (m,) bool, the region's free nodes, its elements,
    the Newton iterations and whether they converged."""
    mesh = body.mesh
    n = mesh.n_nodes
    free = _region(mesh, bad, options.rings)
    free[body.anchors] = False
    elements = np.flatnonzero(free[mesh.tets].any(axis=1))
    nodes = np.unique(mesh.tets[elements])
    index = np.full(n, -1, dtype=np.int64)
    index[nodes] = np.arange(nodes.size)
    sub = TetMesh(mesh.X[nodes], index[mesh.tets[elements]], name=f"{mesh.name} repair")
    held = np.flatnonzero(~free[nodes])
    partial = body.partial_dofs
    partial = partial[index[partial // 3] >= 0]
    sub_partial = 3 * index[partial // 3] + partial % 3
    region = ElasticBody(sub, body.material, held, body.density, True, sub_partial)
    objective = _RegionObjective(
        region, u[nodes], forces[nodes], region.assembler.restrict(w_full[nodes])
    )
    x0 = np.zeros(region.assembler.n_free)
    # the tolerance is relative to the region's external forces (the physics check's
    # scale), or to its internal ones where it carries none
    scale = float(np.linalg.norm(objective.f))
    if scale == 0.0:
        scale = float(np.linalg.norm(objective.gradient(x0)))
    newton = NewtonOptions(rtol=options.rtol, max_iter=int(options.max_iter))
    try:
        result = newton_minimize(objective, x0, scale, newton)
        x, iterations, converged = result.x, result.iterations, True
    except ConvergenceError as exc:
        x, iterations, converged = objective.best[1], len(exc.history) - 1, False
    out = u.copy()
    out[nodes] = objective.pose(x)
    bad_after = np.linalg.det(body.deformation_gradients(out)) < options.j_bad
    return out, bad_after, int(free.sum()), int(elements.size), int(iterations), converged
