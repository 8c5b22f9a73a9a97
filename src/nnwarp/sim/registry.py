"""Every simulation method by name: one registry line per method, one `build` for all.

A method is a builder ``(Setup, BuildOptions) -> Simulator`` (`nnwarp.sim.simulator`)
beside its simulator class, plus a line in `METHODS`. Drivers (scenes, `nnwarp compare`,
`nnwarp bench`, the demo, the viewer, the benchmarks) only ever call `build`; adding a
method is one new file and one line here (docs/simulators.md shows both).

``build(..., device="cuda")`` runs NNWarp's step in torch on that device
(`nnwarp.sim.nnwarp_torch`, imported only then: torch is an optional dependency).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from nnwarp.errors import ParameterError
from nnwarp.sim import baselines, corotational, full, linear, nnwarp
from nnwarp.sim.dynamics_fix import DynamicsFix
from nnwarp.sim.setup import Setup
from nnwarp.sim.simulator import BuildOptions, Simulator

__all__ = ["METHODS", "Method", "build", "parse_methods", "warping_baselines"]

Builder = Callable[[Setup, BuildOptions], Simulator]


@dataclass(frozen=True)
class Method:
    """One registered method.

    Parameters
    ----------
    name : its name on the command line, in scenes and in results.
    label : its name in tables and plots.
    build : its builder.
    warping_baseline : a geometric warp of the linear solution (the paper's Sec. 6
        baselines NNWarp's error is weighed against).
    moves_constraints : it holds prescribed displacements (`nnwarp.sim.prescribed`,
        ``Body.prescribed``); `build` refuses a moving body for the others.
    """

    name: str
    label: str
    build: Builder
    warping_baseline: bool = False
    moves_constraints: bool = False


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("linear", "linear", linear.build, moves_constraints=True),
        Method(
            "modal",
            "modal warping",
            baselines.build_modal,
            warping_baseline=True,
            moves_constraints=True,
        ),
        Method(
            "rotation-strain",
            "rotation-strain warping",
            baselines.build_rotation_strain,
            warping_baseline=True,
        ),
        Method("corotational", "co-rotational linear", corotational.build),
        Method("rotated", "force-rotated linear", nnwarp.build_rotated, moves_constraints=True),
        Method("nnwarp", "NNWarp", nnwarp.build, moves_constraints=True),
        Method("full", "full FEM", full.build, moves_constraints=True),
    )
}
"""Every method, in table order."""


def warping_baselines() -> list[str]:
    """The registered warping baselines (also those registered after import)."""
    return [m.name for m in METHODS.values() if m.warping_baseline]


ALIASES = {"mw": "modal", "rsw": "rotation-strain", "corot": "corotational"}
"""Short names `parse_methods` accepts."""

FIXED_METHODS = ("nnwarp",)
"""Methods whose linear dynamics `BuildOptions.dynamics_fix` corrects (others ignore it)."""

DEVICE_METHODS = ("nnwarp",)
"""Methods that run on a torch device."""


def parse_methods(text: str | Sequence[str]) -> list[str]:
    """Method names from ``"linear,modal,..."`` (or a list), validated, in given order."""
    names = [m.strip().lower() for m in (text.split(",") if isinstance(text, str) else text)]
    names = [ALIASES.get(m, m) for m in names if m]
    bad = [m for m in names if m not in METHODS]
    if bad or not names:
        raise ParameterError(f"unknown method(s) {bad or text!r}; choose from {', '.join(METHODS)}")
    return list(dict.fromkeys(names))


def build(name: str, setup: Setup, options: BuildOptions | None = None) -> Simulator:
    """The simulator of a method for a set-up.

    Parameters
    ----------
    name : a `METHODS` name (or an `ALIASES` key).
    setup : body, stepping and loads.
    options : net, net precision, refinement, device, solver backend, dynamics fix.

    Raises
    ------
    ParameterError
        On an unknown method, a set-up or options of the wrong type, a device for a
        method that runs on the CPU only, or prescribed displacements for a method that
        cannot hold them.
    """
    if not isinstance(name, str):
        raise ParameterError(f"method name must be a string, got {name!r}")
    if not isinstance(setup, Setup):  # a Body or None failed on "no attribute 'body'"
        raise ParameterError(
            f"setup must be a Setup (nnwarp.sim.setup: Setup(Body(mesh, anchors))), got"
            f" {type(setup).__name__}"
        )
    options = BuildOptions() if options is None else options
    if not isinstance(options, BuildOptions):
        raise ParameterError(
            f"options must be a BuildOptions (nnwarp.sim.simulator), got {options!r}"
        )
    (key,) = parse_methods([name])
    on_device = options.device not in ("cpu", "numpy")
    if setup.body.moving is not None and (on_device or not METHODS[key].moves_constraints):
        able = ", ".join(m.name for m in METHODS.values() if m.moves_constraints)
        raise ParameterError(
            f"the {key!r} method{' on a device' if on_device else ''} does not hold"
            f" prescribed displacements (moving constraints); use one of {able} on the CPU"
        )
    if on_device and key not in DEVICE_METHODS:
        raise ParameterError(
            f"device={options.device!r} runs NNWarp's step only, not the {key!r} method"
        )
    # "auto" is no fix on a device, so only a fix asked for by name is refused there
    fix = DynamicsFix.of(options.dynamics_fix, setup.stepping.damping, on_device)
    if fix.active and on_device and key in FIXED_METHODS:
        raise ParameterError(
            f"dynamics_fix={fix.name!r} runs on the numpy path only, not the torch one"
            f" (device {options.device!r}: --device cpu or cuda; the default 'auto' is no"
            " fix there)"
        )
    refine = getattr(options.refine, "iterations", options.refine)
    if on_device and refine:
        raise ParameterError(
            f"refine={refine} runs on the CPU only: the torch step on a device has no"
            " refinement (it was ignored)"
        )
    sim = METHODS[key].build(setup, options)
    if fix.active and key in FIXED_METHODS:
        sim.dynamics_fix = fix
    if on_device:
        from nnwarp.sim.nnwarp_torch import TorchNNWarpSimulator

        device = "cpu" if options.device == "torch-cpu" else options.device
        sim = TorchNNWarpSimulator(sim, device)
    return sim
