"""NNWarp's step in torch, on the CPU or a CUDA GPU (``device="cuda"``).

`TorchNNWarpSimulator` wraps a built `NNWarpSimulator` and runs the same step
(`nnwarp.sim.nnwarp`) with torch tensors on one device:

1. force rotation R_i^T f_i by the curl of the current linear displacement (Rodrigues on
   vectors, as `nnwarp.nn.rotation.rotate_by_curl`);
2. the integrator's inertial right-hand side with the mass and Rayleigh damping operators
   as torch sparse CSR matrices (a lumped mass as a vector), and one pre-factorized
   solve with cholespy's `CholeskySolverD` on the same device;
3. the curl w = W a (the Eq. 6 operator as a sparse CSR matrix) and the 7 per-node inputs
   with the alignment rotations Q (`nnwarp.nn.features.node_features`, ported branch-free
   with `torch.where`);
4. the zero-consistent, coverage-clamped correction of `nnwarp.nn.warp.WarpFrame.correction`
   with the MLP in torch (`TorchMLP`, the numpy `MLP`'s folded weights);
5. u_i = a_i + r Q_i^T y_i, the modal-warping fallback of the coverage guard, anchors at 0.

Nothing is set up twice: the matrices, the warp frame (gradient operator, radius), the
static features, the net and the coverage guard are the wrapped simulator's.

State. The API is the numpy one: `step(state, forces)` takes and returns a `State` of
numpy arrays, with the linear state in ``aux`` exactly as `NNWarpSimulator` (so states are
interchangeable, savable and written by `FrameWriter`). The per-step work stays on the
device: the wrapper keeps the device tensors of the state it returned last, and when that
same `State` object comes back to `step` they are used instead of uploading its arrays
(any other state is uploaded); so its arrays are read-only (an edit in place was
ignored). Per step, the forces go up and one stacked (4,n,3) array
(u, and the linear displacement, velocity, acceleration) comes down; the coverage guard
takes one scalar after the download (the count of nodes outside coverage) and the inputs
only in frames where that count is not zero. Tensors are typed ``Any`` below, as torch is
optional.

Dynamics fix. The torch step has none of `nnwarp.sim.dynamics_fix`'s corrections: it is
the paper's NNWarp step. The default ``BuildOptions(dynamics_fix="auto")`` resolves to
"none" on a device (`nnwarp.sim.dynamics_fix.resolve_fix`), so a default run on a device
is the uncorrected step (on the CPU the default is "warp-energy-turn"); a fix asked for by
name is refused by `nnwarp.sim.registry.build`.

torch and cholespy are imported lazily by the callers (the CLI, the benchmarks) only when
a device is asked for; the numpy runtime never imports this module.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from nnwarp.errors import ParameterError
from nnwarp.fem.loads import ForceField
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.features import N_FEATURES, ZERO_TOL
from nnwarp.nn.mlp import MLP
from nnwarp.nn.rotation import RODRIGUES_TAYLOR_ANGLE
from nnwarp.nn.warp import RELATIVE_FLOOR, WarpFrame, relative_outputs
from nnwarp.sim.baselines import MODAL_TAYLOR_ANGLE
from nnwarp.sim.guard import CoverageGuard
from nnwarp.sim.linear import LinearSimulator, check_forces
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.sim.simulator import built_in
from nnwarp.sim.state import State

try:
    import torch
except ImportError:  # pragma: no cover - torch is the "train" extra
    torch = None

__all__ = [
    "DEVICES",
    "PHASES",
    "TorchMLP",
    "TorchNNWarpSimulator",
    "alignment_rotations_torch",
    "kinematic_features_torch",
    "modal_warp_torch",
    "node_features_torch",
    "resolve_device",
    "rotate_by_curl_torch",
]

DEVICES: tuple[str, ...] = ("cpu", "cuda")
"""Device kinds the command-line options offer."""

PHASES: tuple[str, ...] = (
    "upload",
    "rotation",
    "rhs",
    "solve",
    "expand",
    "curl",
    "features",
    "net",
    "warp",
    "download",
    "guard",
)
"""Phases of one step, in order, as timed by `TorchNNWarpSimulator.profile`."""


def _need_torch(what: str) -> None:
    if torch is None:
        raise ParameterError(
            f"{what} needs torch, which is not installed (pip install 'nnwarp[train]')"
        )


def resolve_device(device: str | Any) -> Any:
    """The torch device for a name, checked to exist here.

    Parameters
    ----------
    device : "cpu", "cuda", "cuda:N" or a `torch.device`.

    Returns
    -------
    torch.device

    Raises
    ------
    ParameterError
        When torch is not installed, the name is not a device, or a CUDA device is asked
        for and none is visible (``torch.cuda.is_available()`` is False) or its index is
        out of range.
    """
    _need_torch(f"device={device!r}")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ParameterError(f"device={device!r} is not a torch device ({exc})") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ParameterError(
                f"device={device!r}: no CUDA device is visible (torch.cuda.is_available() is"
                f" False; torch {torch.__version__}, built for CUDA {torch.version.cuda});"
                " use device='cpu'"
            )
        count = torch.cuda.device_count()
        index = 0 if dev.index is None else dev.index
        if not 0 <= index < count:
            raise ParameterError(
                f"device={device!r}: CUDA device {index} does not exist ({count} visible)"
            )
        dev = torch.device("cuda", index)
    elif dev.type != "cpu":
        raise ParameterError(f"device={device!r}: only 'cpu' and 'cuda' are supported")
    return dev


def _cross(u: Any, v: Any) -> Any:
    """Row-wise u x v of (n,3) tensors."""
    return torch.linalg.cross(u, v, dim=1)


def _norm(v: Any) -> Any:
    """(n,) Euclidean norms of the rows of an (n,3) tensor."""
    return torch.sqrt((v * v).sum(dim=1))


def rotate_by_curl_torch(w: Any, f: Any, transpose: bool = False) -> Any:
    """``exp([w_i]_x) f_i`` (or ``exp(-[w_i]_x) f_i``) by Rodrigues' formula on vectors.

    The torch port of `nnwarp.nn.rotation.rotate_by_curl`, same Taylor branch below an
    angle of 1e-4.

    Parameters
    ----------
    w : (n,3) float64 tensor of rotation vectors (radians).
    f : (n,3) tensor of vectors, same device.
    transpose : apply ``R_i^T``.

    Returns
    -------
    (n,3) tensor of rotated vectors.
    """
    t2 = (w * w).sum(dim=1)
    t = torch.sqrt(t2)
    small = t < RODRIGUES_TAYLOR_ANGLE
    ts = torch.where(small, torch.ones_like(t), t)
    A = torch.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, torch.sin(ts) / ts)
    half = torch.sin(0.5 * ts) / (0.5 * ts)
    B = torch.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, 0.5 * half * half)
    if transpose:
        A = -A
    wf = _cross(w, f)
    return (A[:, None] * wf + B[:, None] * _cross(w, wf)) + f


def modal_warp_torch(w: Any, a: Any) -> Any:
    """``u_i = W_i a_i``, ``W_i = int_0^1 exp(t [w_i]_x) dt`` (`nnwarp.sim.baselines.modal_warp`).

    Parameters
    ----------
    w : (n,3) tensor of per-node curls of a.
    a : (n,3) tensor of linear displacements.

    Returns
    -------
    (n,3) tensor of modally warped displacements.
    """
    t2 = (w * w).sum(dim=1)
    t = torch.sqrt(t2)
    small = t < MODAL_TAYLOR_ANGLE
    ts = torch.where(small, torch.ones_like(t), t)
    half = torch.sin(0.5 * ts) / (0.5 * ts)
    b = torch.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, 0.5 * half * half)
    c = torch.where(small, 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0, (ts - torch.sin(ts)) / ts**3)
    wa = _cross(w, a)
    return a + b[:, None] * wa + c[:, None] * _cross(w, wa)


def kinematic_features_torch(a: Any, w: Any, tol: float = ZERO_TOL) -> Any:
    """(n,3) tensor ``[|a|, |w|, angle(a, w)]`` (`nnwarp.nn.features.kinematic_features`).

    Parameters
    ----------
    a : (n,3) tensor of linear displacements.
    w : (n,3) tensor of curls.
    tol : a vector shorter than this counts as zero (its angle is 0).

    Returns
    -------
    (n,3) tensor; the angle ``atan2(|a x w|, a . w)`` lies in [0, pi].
    """
    na, nw = _norm(a), _norm(w)
    angle = torch.atan2(_norm(_cross(a, w)), (a * w).sum(dim=1))
    angle = torch.where((na > tol) & (nw > tol), angle, torch.zeros_like(angle))
    return torch.stack([na, nw, angle], dim=1)


def _rotation_onto_y(d: Any) -> Any:
    """(n,3,3) minimal rotations taking unit vectors d (n,3) onto +y (axis-angle form)."""
    zero = torch.zeros_like(d[:, 0])
    k = torch.stack([-d[:, 2], zero, d[:, 0]], dim=1)  # d x e_y
    s = _norm(k)
    c = d[:, 1]
    straight = s <= 1e-15
    e_z = torch.zeros_like(d)
    e_z[:, 2] = 1.0
    axis = torch.where(
        straight[:, None], e_z, k / torch.where(straight, torch.ones_like(s), s)[:, None]
    )
    angle = torch.where(
        straight, torch.where(c > 0, zero, torch.full_like(c, np.pi)), torch.atan2(s, c)
    )
    # R = I + sin K + (1 - cos) K^2 with K = [axis]_x and K^2 = axis axis^T - I (unit
    # axis), entry by entry: a batched 3x3 product is slow in torch on the CPU.
    x, y, z = axis[:, 0], axis[:, 1], axis[:, 2]
    sn, cs = torch.sin(angle), torch.cos(angle)
    v = 1.0 - cs
    R = torch.stack(
        [
            cs + v * x * x,
            v * x * y - sn * z,
            v * x * z + sn * y,
            v * y * x + sn * z,
            cs + v * y * y,
            v * y * z - sn * x,
            v * z * x - sn * y,
            v * z * y + sn * x,
            cs + v * z * z,
        ],
        dim=1,
    )
    return R.reshape(-1, 3, 3)


def alignment_rotations_torch(a: Any, w: Any, tol: float = ZERO_TOL) -> Any:
    """(n,3,3) tensor of alignment rotations Q (`nnwarp.nn.features.alignment_rotations`).

    Same frames and degenerate cases as the numpy function, chosen per node with
    `torch.where` (no data-dependent indexing, so nothing waits for the device).

    Parameters
    ----------
    a : (n,3) tensor of linear displacements.
    w : (n,3) tensor of curls.
    tol : length below which a vector counts as zero.

    Returns
    -------
    (n,3,3) tensor of proper rotations with ``Q a = (0, |a|, 0)``.
    """
    one = torch.ones_like(a[:, 0])
    na, nw = _norm(a), _norm(w)
    use_a = na > tol
    use_w = ~use_a & (nw > tol)
    lost = ~(use_a | use_w)
    e_y = torch.zeros_like(a)
    e_y[:, 1] = 1.0
    d = torch.where(
        use_a[:, None],
        a / torch.where(use_a, na, one)[:, None],
        torch.where(use_w[:, None], w / torch.where(use_w, nw, one)[:, None], e_y),
    )
    w_perp = w - (w * d).sum(dim=1)[:, None] * d
    w_perp = w_perp - (w_perp * d).sum(dim=1)[:, None] * d  # twice (`alignment_rotations`)
    r = _norm(w_perp)
    turn = r > tol * torch.clamp(nw, min=1.0)
    e0 = w_perp / (-torch.where(turn, r, one))[:, None]
    Q = torch.stack([e0, d, _cross(e0, d)], dim=1)
    Q = torch.where(turn[:, None, None], Q, _rotation_onto_y(d))
    eye = torch.eye(3, dtype=a.dtype, device=a.device).expand_as(Q)
    return torch.where(lost[:, None, None], eye, Q)


def node_features_torch(a: Any, w: Any, static: Any, tol: float = ZERO_TOL) -> tuple[Any, Any]:
    """Network inputs and alignment rotations (`nnwarp.nn.features.node_features`).

    Parameters
    ----------
    a : (n,3) tensor of linear displacements (divided by the mesh radius at runtime).
    w : (n,3) tensor of curls.
    static : (n,4) tensor ``StaticFeatures.as_array()`` (geodesic, potential, digression,
        poisson), same device.
    tol : zero-length tolerance.

    Returns
    -------
    features : (n,7) tensor, columns in the order of `nnwarp.nn.features.FEATURE_NAMES`.
    Q : (n,3,3) tensor of alignment rotations.
    """
    if a.shape != w.shape or a.ndim != 2 or a.shape[1] != 3 or static.shape != (len(a), 4):
        raise ParameterError(
            "node_features_torch needs a, w (n,3) and static (n,4), got"
            f" {tuple(a.shape)}, {tuple(w.shape)}, {tuple(static.shape)}"
        )
    x = torch.cat([kinematic_features_torch(a, w, tol), static], dim=1)
    return x, alignment_rotations_torch(a, w, tol)


class TorchMLP:
    """The numpy `MLP` evaluated in torch on one device.

    The standardizations are folded into the first and last layers exactly as
    `MLP` does (in float64, then cast), so float64 outputs match the numpy net to
    round-off.

    Parameters
    ----------
    net : the numpy network.
    device : a torch device (see `resolve_device`).
    dtype : torch.float64 (default) or torch.float32.
    """

    def __init__(self, net: MLP, device: Any, dtype: Any = None) -> None:
        _need_torch("TorchMLP")
        dtype = torch.float64 if dtype is None else dtype
        if dtype not in (torch.float64, torch.float32):
            raise ParameterError(f"TorchMLP dtype must be torch.float64 or float32, got {dtype}")
        acts = {"tanh": torch.tanh_, "relu": torch.relu_}
        if net.activation not in acts:
            raise ParameterError(f"TorchMLP: activation {net.activation!r} is not tanh or relu")
        self.act = acts[net.activation]
        self.dtype = dtype
        self.n_inputs, self.n_outputs = net.n_inputs, net.n_outputs
        ws, bs = list(net.weights), list(net.biases)
        # z0 = (x - m)/s: W0 z0 + b0 = (W0/s) x + (b0 - (W0/s) m); y = (W z + b) s' + m'.
        w_first = ws[0] / net.x_std[None, :]
        bs[0] = bs[0] - w_first @ net.x_mean
        wt = [w_first.T] + [w.T for w in ws[1:]]
        wt[-1] = wt[-1] * net.y_std[None, :]
        bs[-1] = bs[-1] * net.y_std + net.y_mean
        self.weights = [
            torch.tensor(np.ascontiguousarray(w), dtype=dtype, device=device) for w in wt
        ]
        self.biases = [torch.tensor(b, dtype=dtype, device=device) for b in bs]

    def __call__(self, x: Any) -> Any:
        """(N, n_outputs) outputs in physical units for (N, n_inputs) inputs x (any float
        dtype; evaluated in ``self.dtype``)."""
        if x.ndim != 2 or x.shape[1] != self.n_inputs:
            raise ParameterError(
                f"features must have shape (N, {self.n_inputs}), got {tuple(x.shape)}"
            )
        h = x.to(self.dtype)
        last = len(self.weights) - 1
        for k, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.addmm(b, h, w)
            if k < last:
                self.act(h)
        return h


def _csr_tensor(A: sp.spmatrix, device: Any) -> Any:
    """A scipy sparse matrix as a float64 torch sparse CSR tensor on device."""
    A = sp.csr_matrix(A, dtype=np.float64)
    A.sort_indices()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
        return torch.sparse_csr_tensor(
            torch.as_tensor(A.indptr.astype(np.int64), device=device),
            torch.as_tensor(A.indices.astype(np.int64), device=device),
            torch.as_tensor(A.data, device=device),
            size=A.shape,
            check_invariants=False,
        )


class _Operator:
    """x -> A x for a diagonal (stored as a vector) or sparse CSR torch matrix A."""

    def __init__(self, A: object, device: Any) -> None:
        if sp.issparse(A) and A.format == "dia" and A.offsets.tolist() == [0]:
            self.diagonal = torch.as_tensor(A.diagonal(), device=device)
            self.matrix = None
        else:
            self.diagonal = None
            self.matrix = _csr_tensor(A, device)

    def __matmul__(self, x: Any) -> Any:
        return self.diagonal * x if self.matrix is None else self.matrix @ x


class _Rayleigh:
    """x -> alpha M x + beta K x with zero terms skipped (`nnwarp.sim.linear.RayleighOperator`)."""

    def __init__(self, M: _Operator, K: _Operator, alpha: float, beta: float) -> None:
        self.M, self.K, self.alpha, self.beta = M, K, alpha, beta

    def __matmul__(self, x: Any) -> Any:
        out = self.alpha * (self.M @ x) if self.alpha else torch.zeros_like(x)
        if self.beta:
            out = out + self.beta * (self.K @ x)
        return out


@dataclass
class _DeviceState:
    """The device half of a state: free-DOF linear displacement, velocity, acceleration
    (f,) and the curl (n,3) of the linear displacement (for the next force rotation)."""

    u: Any
    v: Any
    acc: Any
    w: Any


class TorchNNWarpSimulator:
    """`NNWarpSimulator`'s step in torch on one device, with the same interface.

    Parameters
    ----------
    sim : a built NNWarp simulator; its matrices, frame, static features, net and
        coverage guard are used (and shared: `set_field` here updates both).
    device : "cpu" (the torch path on the CPU; mainly to check it), "cuda" or "cuda:N".

    Attributes
    ----------
    sim : the wrapped numpy simulator.
    device : the torch device.
    mlp : the net in torch (`TorchMLP`, in the wrapped simulator's ``net_dtype``).
    extrapolated : number of nodes outside coverage in the last step.
    timings : {"step": accumulated seconds of `step`} over `steps` steps (use `profile`
        for the split into `PHASES`).

    Raises
    ------
    ParameterError
        When torch or cholespy is missing, or the device does not exist (e.g. "cuda" with
        no visible GPU), or ``sim`` is not an `NNWarpSimulator`, or it carries a dynamics
        fix (module docstring), prescribed displacements or ``refine``.
    """

    def __init__(self, sim: NNWarpSimulator, device: str | Any = "cpu") -> None:
        if not isinstance(sim, NNWarpSimulator):
            raise ParameterError(
                f"sim must be an NNWarpSimulator to run on a device, got {type(sim).__name__}"
            )
        fix = getattr(sim, "dynamics_fix", None)
        if fix is not None and fix.active:  # the torch step would silently drop it
            raise ParameterError(
                f"dynamics_fix={fix.name!r} runs on the CPU only; the torch step has no fix"
            )
        # (both were dropped: a twisted end never moved, 96 % off; refine=3 stepped unrefined)
        if sim.linear.prescribed is not None:
            raise ParameterError(
                "the torch step does not move prescribed displacements; run NNWarp on the"
                " CPU (device 'cpu' without torch) for a moving support"
            )
        if sim.refine.active:
            raise ParameterError(
                "the torch step is not refined (refine was given); refine on the CPU, or"
                " drop refine"
            )
        self.device = resolve_device(device)
        try:
            import cholespy
        except ImportError:
            raise ParameterError(
                f"device={device!r}: the torch step solves with cholespy, which is not"
                " installed (pip install 'nnwarp[cholespy]')"
            ) from None
        self.sim = sim
        lin = sim.linear
        dev = self.device
        n = self.mesh.n_nodes
        self._n = n
        self._dt = lin.integrator.dt
        self._free = torch.as_tensor(lin.assembler.free_dofs, device=dev)
        self._anchors = torch.as_tensor(np.asarray(self.anchors, dtype=np.int64), device=dev)
        self._partial = torch.as_tensor(np.asarray(sim.partial_dofs, dtype=np.int64), device=dev)
        self._M = _Operator(lin.M_op, dev)
        alpha, beta = lin.rayleigh
        self._C = _Rayleigh(self._M, _Operator(lin.K0, dev), alpha, beta)
        self._W = _csr_tensor(sim.frame.gradient.W, dev)
        A = sp.csc_matrix(lin.system, dtype=np.float64)
        A.sort_indices()
        self._solver = cholespy.CholeskySolverD(
            A.shape[0],
            torch.as_tensor(A.indptr.astype(np.int32), device=dev),
            torch.as_tensor(A.indices.astype(np.int32), device=dev),
            torch.as_tensor(A.data, device=dev),
            cholespy.MatrixType.CSC,
        )
        net_dtype = torch.float32 if sim.net_dtype is np.float32 else torch.float64
        self.mlp = TorchMLP(sim.net, dev, net_dtype)
        self._relative = relative_outputs(sim.net)
        cov = sim.guard.coverage
        self._coverage = None if cov is None else tuple(torch.as_tensor(c, device=dev) for c in cov)
        self._refresh_static()
        self._last: tuple[State, _DeviceState] | None = None
        self.extrapolated = 0
        self.timings = {"step": 0.0}
        self.steps = 0

    @classmethod
    def create(
        cls, mesh: TetMesh, anchors: np.ndarray, net: MLP, device: str | Any = "cpu", **kwargs: Any
    ) -> TorchNNWarpSimulator:
        """Build the `NNWarpSimulator` (``kwargs`` as its constructor's) and wrap it."""
        return cls(NNWarpSimulator(mesh, anchors, net, **kwargs), device)

    # ---------------------------------------------------------------- the wrapped pieces

    @property
    def mesh(self) -> TetMesh:
        return self.sim.mesh

    @property
    def anchors(self) -> np.ndarray:
        return self.sim.anchors

    @property
    def linear(self) -> LinearSimulator:
        return self.sim.linear

    integrator = built_in("integrator", lambda sim: sim.sim.linear.integrator)
    rayleigh = built_in("rayleigh", lambda sim: sim.sim.linear.rayleigh)

    @property
    def frame(self) -> WarpFrame:
        return self.sim.frame

    @property
    def net(self) -> MLP:
        return self.sim.net

    @property
    def guard(self) -> CoverageGuard:
        return self.sim.guard

    @property
    def guard_stats(self) -> dict[str, object]:
        """Coverage counters since the last `init_state` (see `CoverageGuard.stats`)."""
        return self.sim.guard.stats

    @property
    def on_extrapolation(self) -> str:
        return self.sim.on_extrapolation

    @property
    def field(self) -> ForceField:
        return self.sim.field

    def set_field(self, field: ForceField) -> None:
        """Recompute the field-dependent static features (here and in the wrapped sim)."""
        self.sim.set_field(field)
        self._refresh_static()

    def _refresh_static(self) -> None:
        self._static_of = self.sim.static  # (which features the tensor holds)
        self._static = torch.as_tensor(self.sim.static.as_array(), device=self.device)

    def linear_state(self, state: State) -> State:
        """The linear simulator's state carried inside a warped state (numpy arrays)."""
        return self.sim.linear_state(state)

    def warped_rates(
        self, state: State, u: np.ndarray, linear: State
    ) -> tuple[np.ndarray, np.ndarray]:
        """(v, acc) (n,3) of the warped body at u (n,3) after ``state``, the linear model
        at ``linear``, as the wrapped simulator's (`WarpedDynamics.warped_rates`)."""
        return self.sim.warped_rates(state, u, linear)

    def with_consistent_acceleration(self, state: State, forces: np.ndarray) -> State:
        """Newmark's consistent start, as the wrapped simulator's
        (`WarpedDynamics.with_consistent_acceleration`)."""
        return self.sim.with_consistent_acceleration(state, forces)

    def kinetic_energy(self, state: State) -> float:
        """0.5 v^T M v of the (warped) velocity, with the linear model's mass matrix."""
        return self.sim.kinetic_energy(state)

    def equilibrium(self, forces: np.ndarray) -> tuple[np.ndarray, bool]:
        """NNWarp's static pose, by the wrapped numpy simulator (a one-off solve)."""
        return self.sim.equilibrium(forces)

    def close(self) -> None:
        """Release the wrapped simulator's resources (device memory goes with self)."""
        self.sim.close()

    # ------------------------------------------------------------------------ stepping

    def init_state(self) -> State:
        """Body at rest; also starts a new run of the coverage guard's counters."""
        # (its device zeros were kept for this state, so an in-place fill of its aux,
        # a start elsewhere, was ignored: the step 99 % off; it is uploaded at the step)
        self._last = None
        return self.sim.init_state()

    def _sync(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    def _upload(self, state: State) -> _DeviceState:
        """The device half of a state: cached when it is the state `step` returned last."""
        if self._last is not None and self._last[0] is state:
            return self._last[1]
        lin = self.linear_state(state)
        dev = self.device

        def upload(x: np.ndarray) -> Any:
            # A copy: states the numpy step returned are read-only (its caches key on them),
            # which torch cannot wrap.
            return torch.tensor(np.asarray(x, dtype=np.float64), device=dev)

        def free(x: np.ndarray) -> Any:
            t = upload(x).reshape(-1)
            if t.numel() != 3 * self._n:
                raise ParameterError(
                    f"state arrays must have shape ({self._n}, 3), got {np.shape(x)}"
                )
            return t[self._free]

        u = upload(lin.u).reshape(-1, 3)
        return _DeviceState(free(lin.u), free(lin.v), free(lin.acc), self._curl(u))

    def _curl(self, a: Any) -> Any:
        return (self._W @ a.reshape(-1)).reshape(-1, 3)

    def _expand(self, x: Any) -> Any:
        """(k,f) free-DOF vectors -> (k,n,3) nodal vectors with zeros at the anchors."""
        out = torch.zeros((x.shape[0], 3 * self._n), dtype=x.dtype, device=x.device)
        out.index_copy_(1, self._free, x)
        return out.reshape(x.shape[0], self._n, 3)

    def _correction(self, x: Any) -> Any:
        """Aligned corrections y (n,3) (`WarpFrame.correction` with the guard's clamp)."""
        n = len(x)
        x0 = torch.cat([torch.zeros_like(x[:, :2]), x[:, 2:]], dim=1)
        scale = torch.clamp(x[:, 0], min=RELATIVE_FLOOR)[:, None] if self._relative else None
        if self.sim.guard.clamp_range is not None and self._coverage is not None:
            lo, hi = self._coverage
            x, x0 = torch.clamp(x, lo, hi), torch.clamp(x0, lo, hi)
        both = self.mlp(torch.cat([x, x0]))
        y = (both[:n] - both[n:]).to(torch.float64)
        return y * scale if scale is not None else y

    def _outside(self, x: Any) -> Any:
        """(n,) bool tensor of the free nodes whose inputs x (n,7) leave the coverage box,
        or None when the net records no coverage."""
        if self._coverage is None:
            return None
        lo, hi = self._coverage
        mask = ((x < lo) | (x > hi)).any(dim=1)
        return mask.index_fill_(0, self._anchors, False)

    def _record(self, x: Any, mask: Any) -> None:
        """Count the frame in the coverage guard (after the download: the device is idle,
        so the count is the only wait, and the inputs come down only when it is not 0)."""
        count = 0 if mask is None else int(mask.sum())
        if count:
            self.sim.guard.record(x.cpu().numpy(), ignore=self.anchors)
        else:
            # A frame with nothing outside: the guard needs no inputs to count it.
            self.sim.guard.record(np.empty((0, N_FEATURES)))
        self.extrapolated = count

    def _warp(self, a: Any, w: Any, mark: Any) -> tuple[Any, Any, Any]:
        """Warped displacement u (n,3) of the linear displacement a (n,3) with curl w (n,3),
        with the inputs x (n,7) and the outside-coverage mask (n,) or None."""
        r = self.sim.frame.radius
        if self.sim.static is not self._static_of:  # a set_field on the wrapped simulator
            self._refresh_static()  # (its old features were stepped with: 2.5 % off)
        x, Q = node_features_torch(a / r, w, self._static)
        mark("features")
        y = self._correction(x)
        mark("net")
        mask = self._outside(x)
        u = a + r * torch.einsum("nji,nj->ni", Q, y)
        if mask is not None and self.sim.guard.policy == "fallback":
            u = torch.where(mask[:, None], modal_warp_torch(w, a), u)
        u.index_fill_(0, self._anchors, 0.0)
        if len(self._partial):
            u = u.reshape(-1).index_fill_(0, self._partial, 0.0).reshape(-1, 3)
        mark("warp")
        return u, x, mask

    def _step(self, state: State, forces: np.ndarray, marks: list | None) -> State:
        if marks is None:

            def mark(_: str) -> None:
                return None
        else:

            def mark(name: str) -> None:
                self._sync()
                marks.append((name, time.perf_counter()))

        mark("start")
        f = check_forces(forces, self._n)
        prev = self._upload(state)
        f_t = torch.as_tensor(f, device=self.device)
        mark("upload")
        f_rot = rotate_by_curl_torch(prev.w, f_t, transpose=True)
        mark("rotation")
        integ = self.sim.linear.integrator
        rhs = f_rot.reshape(-1)[self._free] + integ.inertial_rhs(
            self._M, self._C, prev.u, prev.v, prev.acc
        )
        mark("rhs")
        x1 = torch.zeros_like(rhs)
        self._solver.solve(rhs.contiguous(), x1)
        mark("solve")
        v1, a1 = integ.update(prev.u, prev.v, prev.acc, x1)
        linear = self._expand(torch.stack([x1, v1, a1]))
        a = linear[0]
        mark("expand")
        w = self._curl(a)
        mark("curl")
        u, x, mask = self._warp(a, w, mark)
        host = torch.cat([u[None], linear]).cpu().numpy()
        mark("download")
        self._record(x, mask)
        mark("guard")
        u_np, a_np, v_np, acc_np = host[0], host[1], host[2], host[3]
        v, acc = self.warped_rates(state, u_np, State(a_np, v_np, acc_np))
        for array in (u_np, v, acc, a_np, v_np, acc_np):  # the device copy is what is stepped
            array.flags.writeable = False
        aux = {"u_linear": a_np, "v_linear": v_np, "acc_linear": acc_np}
        out = State(u_np, v, acc, state.time + self._dt, aux)
        self._last = (out, _DeviceState(x1, v1, a1, w))
        return out

    def step(self, state: State, forces: np.ndarray) -> State:
        """Advance one step under external nodal forces (n,3); numpy arrays in and out.

        Parameters
        ----------
        state : the previous state (from `init_state` or `step`, or any `State` with the
            linear state in aux: it is then uploaded).
        forces : (n,3) external nodal forces.

        Returns
        -------
        State with u (n,3) warped displacement, v and acc (n,3) its velocity and
        acceleration (`WarpedDynamics.warped_rates`), and aux as `NNWarpSimulator.step`.
        """
        t0 = time.perf_counter()
        out = self._step(state, forces, None)
        self.timings["step"] += time.perf_counter() - t0
        self.steps += 1
        return out

    def profile(self, state: State, forces: np.ndarray) -> tuple[State, dict[str, float]]:
        """One `step`, with the device synchronized after each phase and each timed.

        Returns
        -------
        state : the new state.
        seconds : {phase: seconds} for every name of `PHASES`.
        """
        marks: list[tuple[str, float]] = []
        out = self._step(state, forces, marks)
        seconds = {name: t - marks[k][1] for k, (name, t) in enumerate(marks[1:])}
        return out, seconds

    def warp(self, a: np.ndarray) -> np.ndarray:
        """(n,3) warped displacement for a linear displacement a (n,3) (numpy in and out;
        counted by the coverage guard like `NNWarpSimulator.warp`)."""
        a = np.asarray(a, dtype=np.float64)
        if a.shape != (self._n, 3):
            raise ParameterError(f"a must have shape ({self._n}, 3), got {a.shape}")
        a_t = torch.as_tensor(a, device=self.device)
        u, x, mask = self._warp(a_t, self._curl(a_t), lambda _: None)
        out = u.cpu().numpy()
        self._record(x, mask)
        return out
