"""NNWarp's method chosen for the body at hand, without a reference solution.

Which NNWarp is best depends on the body: the shipped beam-trained net is the most
accurate on beams and on the authors' armadillo, the family-trained net
(``neo-hookean-family``, docs/pipeline.md) on bodies standing on their anchors and on
the dragon at small deformations, NNWarp substructured on the authors' domains on the
dragon and the armadillo at large ones (docs/results.md, "Generalization off the
beam"). `choose_static` computes every candidate's static pose under the load and keeps
the one with the smallest a-posteriori error estimate of `nnwarp.sim.refine.Refiner.
estimate`, ||R S^-1 R^T r(u)|| / ||u||: the displacement one preconditioned
refinement step would still add, relative to the displacement. That is the length of
the step towards the material's equilibrium, so it weighs a pose's error the way the
relative L2 error does; the potential energy Phi(u) - Phi(u*) ~ 1/2 ||u - u*||_H^2 and
the residual weigh the error in the energy norm instead, where a few kinked or nearly
inverted elements (a substructured pose's interfaces, a net's local noise) outweigh a
globally wrong shape. Measured over the suite's 204 cases (docs/results.md) the
three criteria are about equally good: the estimate and the lowest energy each pick the
candidate closest to full FEM in 145, the residual in 142, and the estimate's picks are
the closest on average (4.6 % above the best candidate's error, energy 5.1 %, residual
4.9 %). On the dragon under gravity it picks substructured at the 10 and 25 % levels
(5.4 and 6.6 %, the family net 8.0 and 19.8 %); before the repair of inverted elements
(`nnwarp.sim.repair`) the lowest energy picked the family net's 19.8 % at 25 %.

The candidates are warps only (linear elasticity and the force-rotated pose are not):
their error estimates are small because their poses are smooth, not because they are
right (on the dragon at 25 %, linear's estimate is 0.22 at 35.6 % error, the family
net's 0.41 at 19.8 %). With them among the candidates, the chosen pose's median error
over linear's on the big models would be 0.65 instead of 0.32.

    choice = choose_static(setup, domains=Domains.from_file(mesh, "dragon4.domains.txt"))
    choice.name, choice.u, choice.reason   # e.g. "substructured", (n,3), "..."
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from nnwarp.errors import NNWarpError, ParameterError
from nnwarp.fem.materials import canonical_material
from nnwarp.nn.nets import FAMILY_NET, load_shipped_net
from nnwarp.sim.registry import build
from nnwarp.sim.residual import setup_check
from nnwarp.sim.setup import Setup, Stepping
from nnwarp.sim.simulator import BuildOptions
from nnwarp.sim.threads import one_blas_thread
from nnwarp.substructure.domains import Domains
from nnwarp.substructure.simulate import build_substructured

__all__ = [
    "CRITERIA",
    "SETTLE",
    "Candidate",
    "Choice",
    "candidate_nets",
    "choose_static",
]

SETTLE = Stepping("implicit-euler", 0.05, (4.0, 0.01))
"""The stepping that settles a substructured static pose (the paper's damped dynamics;
its equilibrium does not depend on it); also `nnwarp.evaluate.compare`'s."""


CRITERIA = ("estimate", "potential", "residual")
"""What a choice minimizes: the error estimate (default), the potential energy
Psi(u) - f^T u, or the relative equilibrium residual."""


@dataclass
class Candidate:
    """One candidate's static pose and its reference-free figures.

    Attributes
    ----------
    name : "nnwarp" (the given or shipped net), "family", "substructured", ...
    u : (n,3) its static pose.
    estimate, potential, residual : the error estimate, Psi(u) - f^T u and the
        relative equilibrium residual.
    inverted : elements with det F < 0.1.
    converged : whether its static solve converged (fixed point, or settled).
    seconds : wall time of its solve.
    failed : why it has no pose ("" when it has one).
    """

    name: str
    u: np.ndarray | None = None
    estimate: float = np.inf
    potential: float = np.inf
    residual: float = np.inf
    inverted: int = 0
    converged: bool = False
    seconds: float = 0.0
    failed: str = ""

    def as_dict(self) -> dict:
        """The figures, for JSON (no pose)."""
        if self.failed:
            return {"failed": self.failed}
        return {
            "estimate": self.estimate,
            "potential": self.potential,
            "residual": self.residual,
            "inverted": self.inverted,
            "converged": self.converged,
            "seconds": self.seconds,
        }


@dataclass
class Choice:
    """What `choose_static` chose and why.

    Attributes
    ----------
    name : the chosen candidate's name.
    u : (n,3) its pose.
    criterion : the `CRITERIA` name it minimized.
    candidates : name -> `Candidate`, in the order they ran.
    rotated : (n,3) the force-rotated fixed point a = K^-1 R(a)^T f that every full-space
        candidate warps (net-independent: solved once, for the first; a refinement's
        "rotated" start, `NNWarpSimulator.static_starts`).
    """

    name: str
    u: np.ndarray
    criterion: str
    candidates: dict[str, Candidate] = field(default_factory=dict)
    rotated: np.ndarray | None = None

    @property
    def reason(self) -> str:
        """One line: the chosen candidate and every candidate's figure."""
        parts = []
        for c in self.candidates.values():
            if c.failed:
                parts.append(f"{c.name} failed ({c.failed[:60]})")
            else:
                parts.append(f"{c.name} {getattr(c, self.criterion):.3g}")
        return f"chose {self.name}: the smallest {self.criterion} of " + ", ".join(parts)

    def as_dict(self) -> dict:
        """The choice for JSON: "chosen", "criterion", "reason", "candidates"."""
        return {
            "chosen": self.name,
            "criterion": self.criterion,
            "reason": self.reason,
            "candidates": {k: c.as_dict() for k, c in self.candidates.items()},
        }


def candidate_nets(material: str, net: object | None = None) -> dict[str, object]:
    """The full-space candidates' nets: "nnwarp" (`net`, default the shipped net of the
    material: for Neo-Hookean the beam-trained one) and, for a Neo-Hookean body, "family"
    (the shipped family-trained net)."""
    nets = {"nnwarp": net if net is not None else load_shipped_net(material)}
    if canonical_material(material) == "neo-hookean":  # ("neohookean" lost it)
        nets["family"] = load_shipped_net(FAMILY_NET)
    return nets


def choose_static(
    setup: Setup,
    forces: np.ndarray | None = None,
    nets: Mapping[str, object] | None = None,
    domains: Domains | None = None,
    criterion: str = "estimate",
    net_dtype: str = "float64",
    workers: int = 1,
    domain_net: object | None = None,
    progress: Callable[[str], None] | None = None,
) -> Choice:
    """The static pose of the best NNWarp candidate for a set-up, chosen without a
    reference (see the module docstring).

    Parameters
    ----------
    setup : body and loads (its stepping is unused; the substructured candidate settles
        with `SETTLE`).
    forces : (n,3) external nodal forces; default ``setup.forces()``.
    nets : name -> net of the full-space candidates; default `candidate_nets`.
    domains : substructuring domains: adds the "substructured" candidate.
    criterion : a `CRITERIA` name.
    net_dtype : the nets' precision.
    workers : processes of the substructured candidate (1 or 2).
    domain_net : the substructured candidate's net; default the family net for a
        Neo-Hookean body (on the dragon at 25 %: 6.7 % against the beam net's 12.7 %),
        else the shipped one.
    progress : called with a line per candidate.

    Returns
    -------
    `Choice`.

    Raises
    ------
    ParameterError
        On an unknown criterion, or when no candidate gives a pose.
    """
    if criterion not in CRITERIA:
        raise ParameterError(f"unknown criterion {criterion!r}; choose from {', '.join(CRITERIA)}")
    with one_blas_thread():  # solves between compiled passes (`nnwarp.sim.threads`)
        return _choose(
            setup, forces, nets, domains, criterion, net_dtype, workers, domain_net, progress
        )


def _choose(
    setup: Setup,
    forces: np.ndarray | None,
    nets: Mapping[str, object] | None,
    domains: Domains | None,
    criterion: str,
    net_dtype: str,
    workers: int,
    domain_net: object | None,
    progress: Callable[[str], None] | None,
) -> Choice:
    """`choose_static` (its arguments as there, the criterion checked)."""
    material = setup.body.material
    nets = dict(nets) if nets is not None else candidate_nets(material)
    if not nets:
        raise ParameterError("choose_static needs at least one full-space net")
    f = setup.forces() if forces is None else np.asarray(forces, dtype=np.float64)
    check = setup_check(setup)
    elastic = check.body
    candidates: dict[str, Candidate] = {}
    estimator = None

    def measure(c: Candidate) -> None:
        r = check.static(c.u, f)
        c.residual, c.inverted = r.relative, r.inverted
        c.potential = float(elastic.energy(c.u) - np.sum(f * c.u))
        c.estimate = estimator.static_error_estimate(c.u, f)
        candidates[c.name] = c
        if progress is not None:
            progress(
                f"auto: {c.name} estimate {c.estimate:.3g}, potential {c.potential:.6g},"
                f" residual {c.residual:.3g}, J < 0.1: {c.inverted} ({c.seconds:.1f} s)"
            )

    rotated = None
    for name, net in nets.items():
        t0 = time.perf_counter()
        sim = build("nnwarp", setup, BuildOptions(net=net, net_dtype=net_dtype, static=True))
        # the fixed point does not depend on the net: the later nets start at the first's
        # (converged in a step; the dragon's took 78 iterations, 0.75 s, per net before)
        u, a, info = sim.quasi_static(f, a0=rotated)
        rotated = a if rotated is None else rotated
        estimator = estimator or sim
        c = Candidate(name, u, converged=bool(info["converged"]))
        c.seconds = time.perf_counter() - t0
        measure(c)
    if domains is not None:
        t0 = time.perf_counter()
        if domain_net is None:
            domain_net = nets.get("family", next(iter(nets.values())))
        settle = Setup(setup.body, SETTLE, setup.loads)
        options = BuildOptions(net=domain_net, net_dtype=net_dtype)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # merged anchored domains, loops
                with build_substructured(settle, options, domains, workers) as sub:
                    u, settled = sub.equilibrium(f)
            c = Candidate("substructured", u, converged=settled)
            c.seconds = time.perf_counter() - t0
            measure(c)
        except NNWarpError as exc:  # e.g. a domain frame turning too fast to settle
            candidates["substructured"] = Candidate(
                "substructured", failed=str(exc).split("\n")[0][:200]
            )
    scored = {k: getattr(c, criterion) for k, c in candidates.items() if not c.failed}
    scored = {k: v for k, v in scored.items() if np.isfinite(v)}
    if not scored:
        raise ParameterError("choose_static: no candidate gave a pose with a finite figure")
    best = min(scored, key=scored.get)
    return Choice(best, candidates[best].u, criterion, candidates, rotated)
