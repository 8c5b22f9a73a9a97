"""Training poses by the linear-nonlinear correspondence of the paper's Eq. 7.

For one sampled force field, the magnitude ramps in equal increments. At each magnitude:

1. the quasi-static linear pose a solves K a = R(a_prev)^T f, the external force rotated
   back to the rest orientation with the rotations of the previous pose (the runtime's
   force rotation). This is the heavily-mass-damped linear dynamics of the paper taken
   to its limit, where acceleration vanishes (``linear="lagged"``, the default). With
   ``linear="fixed-point"`` a is instead the fixed point a = K^-1 R(a)^T f at each
   magnitude, the static pose NNWarp warps (`NNWarpSimulator.quasi_static`), by the same
   under-relaxed, safeguarded iteration warm-started from the previous magnitude's a.
   The lagged step is unstable for a slender body pulled nearly along its axis: the
   curl of the stretched pose turns part of the pull across the body, which is some 100
   times softer in bending, and within two or three magnitudes the pose is thrown past
   the cap (measured on the authors' beam pulled along -x: |a|/r 0.15, 0.31, then 1.07
   and 28), so such a field gives two poses on the branch before the ramp stops at the
   cap; the fixed point follows the branch from rest (docs/results.md,
   "Generalization");
2. R = exp([w(a)]_x) per node from Eq. 6, and the nonlinear u solves f_int(u) = R K a by
   Newton with a Wolfe line search, warm-started from the previous pose;
3. every free node gives a pair: the 7 features of a and the target Q_i (u_i - a_i) / r
   in the aligned frame (see `nnwarp.nn.warp`).

The ramp stops once the largest nonlinear displacement exceeds `max_displacement` on the
model scaled into the unit sphere (the paper's cap of 2), after `steps` poses, or when
Newton fails at a magnitude (the poses before it are kept).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from nnwarp.data.fields import FieldSpec
from nnwarp.errors import ConvergenceError, ParameterError
from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.materials import (
    MATERIAL_NAMES,
    canonical_material,
    material_by_name,
    material_class,
)
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.rotation import rotate_nodal
from nnwarp.nn.warp import WarpFrame
from nnwarp.sim.full import solve_static
from nnwarp.sim.linear import LinearSimulator
from nnwarp.sim.nnwarp import safeguarded_fixed_point
from nnwarp.solvers.newton import NewtonOptions

TRAINING_YOUNG = 1.0e4
"""Young's modulus (Pa) of the training poses (the paper's set-up). It only scales the
forces the poses are made under, so a net trained at it serves any E."""

LINEAR_POSES = ("lagged", "fixed-point")
"""How each pose's linear displacement a is found (see the module docstring)."""


MAX_DISPLACEMENT_CAP = 100.0
"""The largest ``max_displacement`` a configuration takes: 50 x the paper's 2 (|u| / r on
the unit-sphere model); an infinite one ran every ramp to the force limit and failed
naming "force on node 0", not the option."""


@dataclass(frozen=True)
class PoseConfig:
    """How poses are generated for each force field.

    Parameters
    ----------
    material : nonlinear material name ("corotational", "stvk", "neo-hookean").
    young : Young's modulus; it only scales the forces (not a network input).
    density : mass density (only enters through the force fields, per unit volume).
    steps : poses per field at most: equal magnitude increments up to `overshoot` times
        the magnitude at which the (unrotated) linear pose reaches the cap.
    overshoot : how far past the linear estimate the ramp may go (the rotated forces
        and the nonlinear material deform less than the linear estimate).
    max_displacement : cap on max_i |u_i| / r (the paper's 2 on the unit-sphere model).
    newton_rtol : Newton's relative residual tolerance.
    linear : "lagged" (the paper's, rotations of the previous pose) or "fixed-point"
        (a = K^-1 R(a)^T f at each magnitude); left out of `as_dict` when "lagged", so
        that datasets made before the option existed keep their configuration and
        checksums.
    """

    material: str = "neo-hookean"
    young: float = TRAINING_YOUNG
    density: float = 1.0
    steps: int = 20
    overshoot: float = 1.5
    max_displacement: float = 2.0
    newton_rtol: float = 1e-7
    linear: str = "lagged"

    def __post_init__(self) -> None:
        if material_class(self.material) is None:  # before any folder or task is made
            raise ParameterError(
                f"unknown material {self.material!r}; valid names: {', '.join(MATERIAL_NAMES)}"
            )
        # one name a material: nets' hidden layers and pooling compare it as a string
        # ("StVK" got the 2-layer net, "corot" was refused beside "corotational")
        object.__setattr__(self, "material", canonical_material(self.material))
        if self.linear not in LINEAR_POSES:
            raise ParameterError(
                f"linear must be one of {', '.join(LINEAR_POSES)}, got {self.linear!r}"
            )
        if self.steps < 1:
            raise ParameterError(f"steps must be at least 1, got {self.steps}")
        if not 0 < self.young < float("inf"):
            raise ParameterError(f"young (Young's modulus) must be > 0, got {self.young}")
        if not 0 < self.density < float("inf"):
            raise ParameterError(f"density must be > 0, got {self.density}")
        if not 0 < self.overshoot < float("inf"):
            raise ParameterError(f"overshoot must be > 0 and finite, got {self.overshoot}")
        if not 0 < self.max_displacement <= MAX_DISPLACEMENT_CAP:
            raise ParameterError(
                f"max_displacement (--max-displacement) must be in (0, {MAX_DISPLACEMENT_CAP:g}]"
                f" times the body's bounding radius, got {self.max_displacement}"
            )

    def as_dict(self) -> dict:
        d = asdict(self)
        if d["linear"] == "lagged":
            del d["linear"]
        return d


def fixed_point_pose(
    lin: LinearSimulator,
    frame: WarpFrame,
    f: np.ndarray,
    a0: np.ndarray,
    iterations: int = 300,
    tol: float = 1e-9,
) -> np.ndarray:
    """The fixed point a = K^-1 R(a)^T f from a0, as `NNWarpSimulator.quasi_static` finds
    it: under-relaxed (omega halved, down to 1/32, when a step fails to shrink by 10 %)
    and safeguarded (a move after which the next step would be over `FIXED_POINT_GROWTH`
    times longer is not taken; omega is halved, down to 1/1024, and the move retried).

    Parameters
    ----------
    lin : the pre-factorized linear simulator.
    frame : the mesh's `WarpFrame` (curl and rotations).
    f : (n,3) external nodal forces.
    a0 : (n,3) start.

    Returns
    -------
    (n,3) linear displacement a.
    """

    def step_from(a: np.ndarray) -> np.ndarray:
        return lin.static_solve(rotate_nodal(frame.rotations(a), f, transpose=True)) - a

    a, _ = safeguarded_fixed_point(step_from, np.array(a0, dtype=np.float64), iterations, tol)
    return a


@dataclass
class FieldPoses:
    """The pairs of one field's poses.

    Attributes
    ----------
    features : (N,7) network inputs.
    targets : (N,3) aligned, scaled corrections.
    pose : (N,) pose index within the field of each pair.
    node : (N,) node index of each pair.
    magnitudes : (P,) force magnitude of each pose.
    newton_iterations : (P,) Newton iterations of each pose's nonlinear solve.
    linear : (P,n,3) linear poses a (kept only when asked, for evaluation).
    nonlinear : (P,n,3) nonlinear poses u (kept only when asked).
    stop_reason : why the ramp ended ("cap", "steps", "newton").
    """

    features: np.ndarray
    targets: np.ndarray
    pose: np.ndarray
    node: np.ndarray
    magnitudes: np.ndarray
    newton_iterations: np.ndarray
    linear: np.ndarray | None
    nonlinear: np.ndarray | None
    stop_reason: str

    @property
    def n_poses(self) -> int:
        return len(self.magnitudes)


def field_poses(
    mesh: TetMesh,
    anchors: np.ndarray,
    spec: FieldSpec,
    config: PoseConfig,
    frame: WarpFrame | None = None,
    keep_poses: bool = False,
) -> FieldPoses:
    """Generate the poses and training pairs of one force field (see module docstring).

    Parameters
    ----------
    mesh : training mesh.
    anchors : (k,) anchored nodes.
    spec : the force field and Poisson ratio.
    config : ramp and solver settings.
    frame : precomputed `WarpFrame` of (mesh, anchors), built when None.
    keep_poses : also return the (P,n,3) linear and nonlinear poses.
    """
    frame = frame or WarpFrame(mesh, anchors)
    lin = LinearSimulator(mesh, anchors, config.young, spec.poisson, config.density)
    asm = lin.assembler
    material = material_by_name(config.material, config.young, spec.poisson)
    body = ElasticBody(mesh, material, anchors, config.density)
    unit = spec.field(1.0).nodal_forces(mesh.X, body.node_volume)
    a_unit = lin.static_solve(unit)
    peak = np.linalg.norm(a_unit, axis=1).max() / frame.radius
    if not peak > 0:
        raise ParameterError("the force field produces no displacement on the free nodes")
    increment = config.overshoot * config.max_displacement / peak / config.steps
    static = frame.static(spec.field(1.0), spec.poisson)
    free = asm.free_nodes
    options = NewtonOptions(rtol=config.newton_rtol, max_iter=40)

    a = np.zeros_like(mesh.X)
    u = np.zeros_like(mesh.X)
    factor = None
    feats, targs, pose_ids, mags, iters, lin_poses, nl_poses = [], [], [], [], [], [], []
    stop = "steps"
    for k in range(config.steps):
        magnitude = (k + 1) * increment
        f = magnitude * unit
        if config.linear == "fixed-point":
            a = fixed_point_pose(lin, frame, f, a)
        else:
            a = lin.static_solve(rotate_nodal(frame.rotations(a), f, transpose=True))
        w = frame.curl(a)
        R = frame.rotations(a)
        ka = asm.expand(lin.K @ asm.restrict(a))
        try:
            u_new, result = solve_static(
                body, rotate_nodal(R, ka), u0=u, options=options, factor=factor, max_substeps=8
            )
        except ConvergenceError:
            stop = "newton"
            break
        u, factor = u_new, result.factor
        x, Q = frame.inputs(a, static, w)
        y = frame.aligned_target(Q, a, u)
        feats.append(x[free])
        targs.append(y[free])
        pose_ids.append(np.full(len(free), k, dtype=np.int32))
        mags.append(magnitude)
        iters.append(result.iterations)
        if keep_poses:
            lin_poses.append(a.copy())
            nl_poses.append(u.copy())
        if np.linalg.norm(u, axis=1).max() / frame.radius > config.max_displacement:
            stop = "cap"
            break
    n = len(mags)
    return FieldPoses(
        features=np.concatenate(feats) if n else np.zeros((0, 7)),
        targets=np.concatenate(targs) if n else np.zeros((0, 3)),
        pose=np.concatenate(pose_ids) if n else np.zeros(0, dtype=np.int32),
        node=np.tile(free.astype(np.int32), n),
        magnitudes=np.asarray(mags, dtype=np.float64),
        newton_iterations=np.asarray(iters, dtype=np.int32),
        linear=np.asarray(lin_poses) if keep_poses else None,
        nonlinear=np.asarray(nl_poses) if keep_poses else None,
        stop_reason=stop,
    )
