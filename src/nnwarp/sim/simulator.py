"""What a simulator is: the `Simulator` protocol every method implements, and the
options a builder takes beside the set-up.

A simulator owns its pre-factorized matrices and steps a small state of plain arrays
(`nnwarp.sim.state.State`), in the spirit of JAX-MD's ``init_fn, step_fn`` pairs:

- ``init_state()``: the body at rest;
- ``step(state, forces)``: one time step under (n,3) external nodal forces;
- ``equilibrium(forces)``: the method's equilibrium under constant forces, and whether its
  solve converged;
- ``close()``: release what the simulator holds (worker processes, device memory).

The equilibrium residual of any pose (the physics check) comes from the set-up, not from
the simulator: `nnwarp.sim.residual.physics_check`. Simulators are made from a
`nnwarp.sim.setup.Setup` by `nnwarp.sim.registry.build`, and stepped by
`nnwarp.sim.run.run_simulation`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from nnwarp.errors import ParameterError
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.sim.state import State

__all__ = ["BuildOptions", "Simulator", "built_in"]


@runtime_checkable
class Simulator(Protocol):
    """The interface of every simulator (see the module docstring).

    Attributes
    ----------
    mesh : the rest mesh.
    """

    mesh: TetMesh

    def init_state(self) -> State: ...

    def step(self, state: State, forces: np.ndarray) -> State: ...

    def equilibrium(self, forces: np.ndarray) -> tuple[np.ndarray, bool]: ...

    def close(self) -> None: ...


def built_in(name: str, read: Callable[[Any], Any], doc: str | None = None) -> property:
    """A read-only property ``name`` (read by ``read(simulator)``) of a setting a
    simulator builds into its matrices, factor and kernels (its integrator, its Rayleigh
    damping; a wrapper's ``read`` gives the wrapped simulator's), with docstring ``doc``.
    Assigning it raises ParameterError: it was half applied before (a new dt
    or damping in the right-hand side, the old one in the factor; u 1.81 relative off a
    simulator built with the new dt after 5 steps)."""

    def refuse(sim: Any, value: object) -> None:
        raise ParameterError(
            f"{type(sim).__name__}.{name} is built into its matrices and factor and cannot"
            f" be changed (got {value!r}); build a new simulator with {name}=..."
        )

    return property(read, refuse, doc=doc or f"The simulator's {name} (read-only, `built_in`).")


@dataclass(frozen=True)
class BuildOptions:
    """What a builder takes beside the `Setup`.

    Parameters
    ----------
    net : NNWarp's network (an `nnwarp.nn.mlp.MLP`); None: the shipped net of the
        body's material.
    net_dtype : "float32" (the fast path, outputs within ~1e-7 relative of float64) or
        "float64": the precision NNWarp evaluates its net in.
    solve_dtype : "float32" (default: the step's factor stored in float32 for the
        compiled solves, which still sum in float64; within ~1e-7 relative of float64)
        or "float64": how NNWarp's and the linear method's step store their factor
        (`nnwarp.sim.linear.LinearSimulator` ``factor_dtype``).
    refine : quasi-Newton iterations refining each NNWarp step or static pose toward the
        material's solution (0: none; `nnwarp.sim.refine`).
    device : "cpu" (numpy) or a torch device ("cuda", "cuda:N"; also "torch-cpu" for
        the torch path on the CPU): where NNWarp's step runs
        (`nnwarp.sim.nnwarp_torch`). Other methods run on the CPU only.
    backend : the sparse Cholesky backend (`nnwarp.solvers.cholesky`); None: the best.
    dynamics_fix : a correction of NNWarp's linear dynamics, a
        `nnwarp.sim.dynamics_fix.DYNAMICS_FIX_CHOICES` name: "auto" (default:
        "warp-energy-turn" on the CPU, "none" on a torch device), "none" (the paper's
        NNWarp), "warp-energy", ...; other methods ignore it.
    progress : called with a line of text per load step and Newton iteration of the
        long nonlinear static solves (full and co-rotational FEM's `equilibrium`); None:
        silent.
    repair : repair the inverted elements of NNWarp's static poses (plain and
        substructured) by a local nonlinear solve (`nnwarp.sim.repair`); False: the bare
        warp.
    static : the simulator is built for static solves (`equilibrium`, a static
        refinement): NNWarp's, the force-rotated and linear elasticity's step matrix is
        then factorized on a first step, if one comes, not at construction (0.4 s of a
        0.8 s build on the dragon; a choice among nets builds one simulator a net).
    """

    net: Any | None = None
    net_dtype: str = "float32"
    solve_dtype: str = "float32"
    refine: int = 0
    device: str = "cpu"
    backend: str | None = None
    dynamics_fix: str = "auto"
    progress: Callable[[str], None] | None = None
    repair: bool = True
    static: bool = False
