"""The static equilibrium of a scene as a field: ``nnwarp solve SCENE.toml``.

`solve_scene` builds the scene's set-up (body with its anchors and ``[[constraints]]``,
loads) and the simulator of a method through `nnwarp.sim.registry.build`, takes the
method's equilibrium under the scene's constant loads (``Simulator.equilibrium``), and
writes one VTU with the deformed positions as points and, per node:

- ``displacement`` (n,3) and ``displacement_magnitude`` (n,);
- ``von_mises`` (n,): the von Mises equivalent of the Cauchy stress of the body's own
  material at that displacement, volume-averaged from the tets (`nnwarp.fem.stress`);
- ``green_strain`` (n,): the Frobenius norm of the Green strain, averaged likewise;
- ``residual`` (n,): |r_i| of the physics check f - f_int(u) under the body's material
  (`nnwarp.sim.residual.setup_check`; zero on fixed DOFs);
- ``fixed_components`` (n,): how many of the node's components are held (0 to 3).

Its points are the deformed positions, as a simulation's frames (the rest positions are
the points minus ``displacement``). Full FEM
reports each load step and Newton iteration through ``progress``.

An NNWarp pose (``nnwarp``, ``rotated``, ``auto``) also gets the a-posteriori error
estimate of `nnwarp.sim.nnwarp.NNWarpSimulator.static_error_estimate` (the displacement
one preconditioned refinement step would still add, relative to the displacement; no
reference needed), and a warning where it is above `ESTIMATE_WARNING` or the pose has
elements with J < 0.1 (on the dragon under gravity at 25 % of its size, NNWarp's
estimate is 3e5 with 806 such elements, the pose 70 % off full FEM's). The estimate
ranks poses by their error; it is no error bar. A refined pose is estimated with the
rest K alone (`nnwarp.sim.refine.REFINED_ESTIMATE_SHIFT`): the same dragon refined by
``--refine 10`` from the linear pose (the lowest-energy start) alone is 13.5 % off with
an estimate of 0.104 (the unrefined rule said 0.018), so the refinement goes on from
the next start (`nnwarp.sim.refine.RefineOptions.retry`) and ends 3.6 % off (estimate
0.025); a refined pose still far off is warned about with more iterations named as the
cure. A pose whose relative residual exceeds ``[method] max_residual`` is warned about
too, and written: ``[method] on_residual``'s stop and refine act on ``simulate``'s frames
(a static pose is refined by ``--refine K``).

With ``--refine K`` (``[method] refine``), ``auto`` and a substructured pose (``[mesh]
domains``) are refined as the generalization suite's "refined" row is: full-space
NNWarp's refinement from the lowest-energy of every candidate's pose (the substructured
one) and the force-rotated and linear poses (the dragon at 25 % with its authors'
domains: 1.6 % after ten iterations, from the substructured pose).

``method="auto"`` (``nnwarp solve SCENE --method auto``) is NNWarp chosen for the body
without a reference (`nnwarp.evaluate.choice.choose_static`): the beam-trained and the
family-trained nets' static poses and, where the scene has ``[mesh] domains``,
substructured NNWarp's, whichever has the smallest error estimate; `SolveResult.choice`
says which and why.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nnwarp.errors import NNWarpError, ParameterError
from nnwarp.fem.stress import cauchy_stress, green_strain, nodal_average, von_mises
from nnwarp.files import prepare_output_folder
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.scene import (
    Scene,
    check_anchored,
    scene_domains,
    scene_net,
    scene_setup,
    substructured_simulator,
)
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.sim.recording import write_vtu
from nnwarp.sim.refine import RefineInfo
from nnwarp.sim.registry import build, parse_methods
from nnwarp.sim.residual import Residual, setup_check
from nnwarp.sim.simulator import BuildOptions
from nnwarp.sim.stability import linear_stability

__all__ = ["ESTIMATE_WARNING", "SolveResult", "solve_scene"]

ESTIMATE_WARNING = 0.1
"""An NNWarp pose whose error estimate is above this is warned about. The estimate ranks
the true relative error (rank correlation 0.85-0.91 over the generalization suite,
docs/results.md) but is no error bar: on the beam under gravity at resolution (12, 2, 2)
it was 0.072, 0.109, 0.12 and 0.185 where NNWarp was 6.8, 8.0, 4.5 (E = 5000, the
default scene) and 9.1 % off full FEM, and 3e5 on the dragon with 806 elements inverted."""


@dataclass
class SolveResult:
    """What `solve_scene` computed and wrote.

    Attributes
    ----------
    vtu : the VTU file.
    mesh : the rest mesh the field lives on.
    method : the method's name.
    converged : whether the method's equilibrium solve converged.
    residual : the physics check of the pose (`nnwarp.sim.residual.Residual`).
    u : (n,3) the equilibrium displacement.
    von_mises : (n,) nodal von Mises stress (Pa).
    seconds : wall time (set-up, solve, check and writing).
    choice : with ``method="auto"``, the `nnwarp.evaluate.choice.Choice` (else None).
    stability : the buckling check of the load (`nnwarp.sim.stability.Stability.as_dict`;
        None where it could not run).
    estimate : an NNWarp pose's a-posteriori relative error estimate (None for the other
        methods).
    """

    vtu: Path
    mesh: TetMesh
    method: str
    converged: bool
    residual: Residual
    u: np.ndarray
    von_mises: np.ndarray
    seconds: float
    choice: Any = None
    stability: dict | None = None
    estimate: float | None = None

    def summary(self) -> dict[str, Any]:
        """The figures, for JSON and the command line."""
        extra = {} if self.choice is None else {"choice": self.choice.as_dict()}
        if self.stability is not None:
            extra["stability"] = self.stability
        if self.estimate is not None:
            extra["error_estimate"] = self.estimate
        return {
            **extra,
            "vtu": str(self.vtu),
            "method": self.method,
            "converged": self.converged,
            **self.residual.as_dict(),
            "residual_max_node": float(self.residual.nodal.max()),
            "max_displacement": float(np.linalg.norm(self.u, axis=1).max()),
            "von_mises_max": float(np.nanmax(self.von_mises)),
            "seconds": self.seconds,
        }


def solve_scene(
    scene: Scene,
    method: str | None = None,
    folder: str | Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> SolveResult:
    """The static equilibrium of a scene by one method, written as ``<folder>/static.vtu``.

    Parameters
    ----------
    scene : the scene (its ``[method] name`` unless `method` is given).
    method : a registered method name (`nnwarp.sim.registry.METHODS`), or "auto": NNWarp
        chosen for the body (see the module docstring).
    folder : output folder; default the scene's ``[output] folder``.
    progress : called with a line of text per load step and Newton iteration of full
        FEM's solve (e.g. ``print``); None: silent.

    Returns
    -------
    SolveResult.

    Raises
    ------
    ParameterError
        On a bad scene, method or output folder (before any solve).
    ConvergenceError
        When full FEM's Newton solve fails even with load increments.
    """
    t0 = time.perf_counter()
    auto = method == "auto"
    (name,) = parse_methods(["nnwarp" if auto else (method or scene.method.name)])
    where = f"{scene.source}: " if scene.source is not None else ""
    if scene.bodies:
        raise ParameterError(
            f"{where}[[bodies]]: a static solve takes the one body of [mesh]; nnwarp simulate"
            " runs several bodies"
        )
    if scene.colliders:
        raise ParameterError(
            f"{where}[[colliders]]: contact is resolved in time steps only; settle the scene"
            " with nnwarp simulate instead of a static solve"
        )
    if scene.mesh.domains is not None and name != "nnwarp":
        raise ParameterError(
            f"{where}[mesh] domains: substructuring runs the nnwarp method, not {name!r} (which"
            " solves the whole body); drop [mesh] domains or use --method nnwarp or auto"
        )
    if scene.method.refine and name != "nnwarp":
        raise ParameterError(
            f"{where}[method] refine (--refine) refines an NNWarp pose; the method is {name!r}"
            " (use --method nnwarp or auto, or drop the refinement)"
        )
    out = prepare_output_folder(
        Path(folder) if folder is not None else scene.resolve(scene.output.folder),
        "[output] folder (--out)",
    )
    setup = scene_setup(scene)
    check_anchored(scene, setup, method=name)  # NNWarp's features: anchors, gravity's direction
    if auto and setup.body.moving is not None:  # (its refinement zeroed the moving face)
        raise ParameterError(
            f"{where}[[constraints]]: --method auto chooses by an error estimate and refines,"
            " neither of which holds prescribed displacements yet; give --method nnwarp"
            " (unrefined) or full"
        )
    net = None
    if name in ("nnwarp", "rotated") and scene.method.net != "shipped":
        net = scene_net(scene)
    forces = setup.forces()
    stability = _buckling_check(setup, forces, name)
    choice = estimate = None
    if auto:
        from nnwarp.evaluate.choice import candidate_nets, choose_static

        domains = None
        if scene.mesh.domains is not None:
            domains = scene_domains(scene, setup.mesh, setup.anchors)
        nets = candidate_nets(scene.material.model, net)
        workers = scene.mesh.workers  # the substructured candidate's processes
        choice = choose_static(setup, forces, nets, domains, workers=workers, progress=progress)
        chosen = choice.candidates[choice.name]
        u, converged = choice.u, chosen.converged
        estimate = chosen.estimate if np.isfinite(chosen.estimate) else None
        name = f"nnwarp (auto: {choice.name})"
        if scene.method.refine:
            starts = {k: c.u for k, c in choice.candidates.items()}  # every candidate's
            u, estimate, refined_from = _refined(
                setup, forces, starts, scene.method.refine, choice.rotated
            )
            name += refined_from
    elif scene.mesh.domains is not None:  # substructured nnwarp, settled
        options = BuildOptions(net=net, net_dtype="float64", progress=progress)
        with substructured_simulator(scene, setup, options) as sim:
            u, converged = sim.equilibrium(forces)
        name = "nnwarp (substructured)"
        u, estimate, refined_from = _refined(
            setup, forces, {"substructured": u}, scene.method.refine
        )
        name += refined_from
    else:
        options = BuildOptions(
            net=net,
            net_dtype="float64",
            progress=progress,
            refine=scene.method.refine,
            static=True,
        )
        sim = build(name, setup, options)
        try:
            u, converged = sim.equilibrium(forces)
            if isinstance(sim, NNWarpSimulator):  # nnwarp and rotated
                estimate = sim.static_error_estimate(u, forces, sim.refine.active)
                if sim.refine.active and sim.last_refine is not None:
                    name += _refined_from(sim.last_refine)
        finally:
            sim.close()
    if estimate is not None and not np.isfinite(estimate):
        estimate = None  # none for prescribed displacements (`static_error_estimate`)
    u = np.asarray(u, dtype=np.float64)
    residual = setup_check(setup).static(u, forces)
    refined = scene.method.refine or 0
    _warn_if_far(name, residual, estimate, scene.method.max_residual, where, refined)
    body = setup.body.elastic_body()
    F = body.deformation_gradients(u)
    mesh = setup.mesh
    vm = nodal_average(mesh, von_mises(cauchy_stress(body.material, F)))
    strain = nodal_average(mesh, np.linalg.norm(green_strain(F), axis=(1, 2)))
    fixed = np.zeros((mesh.n_nodes, 3), dtype=bool)
    fixed[setup.body.anchors] = True
    fixed.reshape(-1)[setup.body.fixed_dofs] = True
    data = {
        "displacement": u,
        "displacement_magnitude": np.linalg.norm(u, axis=1),
        "von_mises": vm,
        "green_strain": strain,
        "residual": residual.nodal,
        "fixed_components": fixed.sum(axis=1).astype(np.int32),
    }
    vtu = out / "static.vtu"
    # the deformed points, as a simulation's frames have them (`FrameWriter`): rest
    # points read as a pose drew the undeformed body (`nnwarp render static.vtu`)
    write_vtu(vtu, mesh.X + u, mesh.tets, data)
    seconds = time.perf_counter() - t0
    return SolveResult(
        vtu, mesh, name, bool(converged), residual, u, vm, seconds, choice, stability, estimate
    )


def _refined(
    setup: object,
    forces: np.ndarray,
    starts: dict[str, np.ndarray],
    iterations: int,
    rotated: np.ndarray | None = None,
) -> tuple[np.ndarray, float, str]:
    """(u, its error estimate, `_refined_from`'s words, "" unrefined) of full-space
    NNWarp's refinement by ``iterations`` (0: ``starts``' one pose, estimated only) from the
    lowest-energy of ``starts`` and the force-rotated and linear poses (``rotated``: the
    fixed point a choice solved already, else solved here): the generalization suite's
    "refined" row."""
    sim = build("nnwarp", setup, BuildOptions(net_dtype="float64", static=True))
    if not iterations:
        ((_, u),) = starts.items()
        return u, sim.static_error_estimate(u, forces), ""
    u = sim.refine_static({**starts, **sim.static_starts(forces, rotated)}, forces, iterations)
    estimate = sim.static_error_estimate(u, forces, refined=True)
    return u, estimate, _refined_from(sim.last_refine)


def _refined_from(info: RefineInfo) -> str:
    """The words ', refined from START' for a method's name, with the other starts a
    retry refined beside it and their estimates (`nnwarp.sim.refine.RefineOptions.retry`)."""
    text = f", refined from {info.start}"
    others = [f"{k} {v:.3g}" for k, v in info.retried.items() if k != info.start]
    if others:
        text += f" (also refined, estimated: {', '.join(others)})"
    return text


def _warn_if_far(
    method: str,
    residual: Residual,
    estimate: float | None,
    max_residual: float | None,
    where: str,
    refined: int = 0,
) -> None:
    """Warn where a pose is likely far from the material's equilibrium: an NNWarp pose
    whose error estimate is above `ESTIMATE_WARNING` or that has elements with J < 0.1,
    and any pose whose relative residual exceeds the scene's ``[method] max_residual``
    (and its round-off floor, `nnwarp.sim.residual.Residual.resolved`);
    ``refined``: the refinement iterations the pose has had (the cure named is then more
    of them)."""
    if max_residual is not None and residual.relative > max_residual and residual.resolved:
        warnings.warn(
            f"{where}the pose's relative residual {residual.relative:.3g} exceeds [method]"
            f" max_residual = {max_residual:g}; solve writes the pose whatever [method]"
            " on_residual says (its stop and refine act on simulate's frames; a static"
            " pose is refined by --refine K)",
            stacklevel=3,
        )
    if estimate is None or (estimate <= ESTIMATE_WARNING and residual.inverted == 0):
        return
    signs = [f"error estimate {estimate:.3g}"] + (
        [f"{residual.inverted} elements with J < 0.1"] if residual.inverted else []
    )
    if refined:
        more = max(3 * refined, 30)
        times = "iteration" if refined == 1 else "iterations"
        cure = f"refined by {refined} {times}, it needs more (--refine {more})"
    else:
        cure = "refine it (--refine 10, or [method] refine)"
    if not method.startswith("nnwarp (auto"):
        cure += " or let --method auto choose the NNWarp for the body"
    warnings.warn(
        f"{method}'s pose may be well off the material's equilibrium ({', '.join(signs)}): {cure}",
        stacklevel=3,
    )


def _buckling_check(setup: object, forces: np.ndarray, method: str) -> dict | None:
    """The load's buckling check (`nnwarp.sim.stability`), with a warning where the load
    exceeds the linear branch's first buckling load and the method is not full FEM: every
    method built on linear elasticity stays on that branch, full FEM finds another."""
    body = setup.body.elastic_body()
    body.assembler.check_static_support()  # a clear error before the check's warnings
    pose = None
    if setup.body.moving is not None:  # the branch holds the prescribed displacements
        pose = build("linear", setup, BuildOptions(static=True)).static_solve(forces)
    try:
        stability = linear_stability(body, forces, linear_pose=pose)
    except NNWarpError as exc:
        warnings.warn(f"no buckling check: {exc}", stacklevel=3)
        return None
    if stability.buckles and method != "full":
        warnings.warn(
            f"{stability.reason}: {method} stays on the linear branch, the material's"
            " equilibrium (full FEM) is a buckled one",
            stacklevel=3,
        )
    return stability.as_dict()
