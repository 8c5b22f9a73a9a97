"""Where static refinement should start: K quasi-Newton iterations (`nnwarp.sim.refine`)
from each candidate pose of the generalization suite's cases, and how well a
reference-free rule picks the start.

Per case (`nnwarp.evaluate.generalization.run_case`: full FEM's equilibrium and every
method's static pose), the refinement runs from each start alone: the beam net's and the
family net's NNWarp poses, the substructured one where the model has domains, the
force-rotated linear pose of Eq. 6 and the linear pose. Then every rule picks a start:

- ``energy``: the lowest incremental potential at the start (the library's rule,
  `nnwarp.sim.refine.Refiner.static`);
- ``estimate``: the smallest error estimate at the start (`Refiner.estimate`);
- ``smooth``: the lower-energy of the two poses without a net (rotated, linear);
- ``probeP``: the lowest potential after P iterations from every start (costs P more
  iterations a discarded start);
- ``oracle``: the smallest error after K iterations (needs the reference; the bound of
  every rule).

Printed per rule: the cases over the issue's refined goal (2 % at the 5 and 10 % levels,
5 % at 25 %) per level and the worst, over every case and over those where the load does
not buckle the body; and the cases where the refined pose is worse than the unrefined
NNWarp (beam net) and the chosen one.

    python benchmarks/refine_starts.py [--models "beam shape,table"] [--loads gravity,+x,...]
        [--levels 0.05,0.1,0.25] [--iterations 10] [--meshes DIR] [--json FILE]

--models names models or groups of the suite (`nnwarp.evaluate.generalization.models`,
read from --meshes: the folder holding nnwarp-authors/ and classic/); --loads names
`LOADS`; --levels are linear elasticity's largest displacement as a share of the
model's diagonal (each > 0).
"""

from __future__ import annotations

import interrupt_guard  # noqa: F401 - first: Ctrl-C in the imports below is one line

# isort: split
import sys
import time
from pathlib import Path

from common import Figures, add_json_option, add_suite_options, count, parser, run, suite_models
from nnwarp.evaluate.compare import CompareConfig, build_simulator
from nnwarp.evaluate.generalization import (
    REFINED_GOAL,
    load_field,
    models,
    run_case,
)
from nnwarp.evaluate.metrics import relative_l2
from nnwarp.sim.refine import RefineOptions

STARTS = ("nnwarp", "family", "substructured", "rotated", "linear")
METHODS = ("linear", "rotated", "nnwarp", "family", "substructured", "chosen")


def trajectories(model, load: str, level: float, iterations: int) -> dict:
    """One case: its run_case row (poses dropped) and, per start, the error and the
    potential after each of `iterations` iterations and the start's error estimate."""
    row = run_case(model, load, level, METHODS)
    poses = row.pop("poses")
    u_full = poses["full"]
    out = {k: row[k] for k in ("model", "load", "level", "young", "full")}
    out["plain"] = {k: v.get("error") for k, v in row["methods"].items()}
    out["pick"] = row["methods"].get("chosen", {}).get("pick")
    out["starts"] = {}
    if u_full is None:
        return out
    mesh = model.mesh
    field = load_field(load, mesh)
    forces = field.nodal_forces(mesh.X, mesh.node_volumes)
    config = CompareConfig(material="neo-hookean", young=row["young"], poisson=0.3)
    sim = build_simulator("nnwarp", mesh, model.anchors, config)
    sim.set_field(field)
    options = RefineOptions(iterations=iterations, tol=0.0, retry=0.0)
    for name in STARTS:
        if poses.get(name) is None:
            continue
        errors: list[float] = [relative_l2(poses[name], u_full)]
        u = sim.refine_static(
            {name: poses[name]},
            forces,
            options,
            on_iteration=lambda x, errors=errors: errors.append(relative_l2(x, u_full)),
        )
        out["starts"][name] = {
            "errors": errors,
            "final": relative_l2(u, u_full),  # after the repair of inverted elements
            "energies": list(sim.last_refine.energies),
            "estimate": sim.static_error_estimate(poses[name], forces),
        }
    return out


def _after(s: dict, key: str, k: int) -> float:
    values = s[key]
    return values[min(k, len(values) - 1)]


def pick(case: dict, rule: str) -> str:
    """The start a rule picks for a case (see the module docstring)."""
    s = case["starts"]
    if rule == "energy":
        return min(s, key=lambda k: s[k]["energies"][0])
    if rule == "estimate":
        return min(s, key=lambda k: s[k]["estimate"])
    if rule == "smooth":
        return min((k for k in s if k in ("rotated", "linear")), key=lambda k: s[k]["energies"][0])
    if rule.startswith("probe"):
        p = int(rule[5:])
        return min(s, key=lambda k: _after(s[k], "energies", p))
    if rule == "oracle":
        return min(s, key=lambda k: s[k]["final"])
    raise ValueError(rule)


RULES = ("energy", "estimate", "smooth", "probe1", "probe2", "oracle")


def _error(case: dict, rule: str, after: int | None) -> float:
    """The error of the start a rule picks, after the run (None) or `after` iterations."""
    start = case["starts"][pick(case, rule)]
    return start["final"] if after is None else _after(start, "errors", after)


def table(cases: list[dict], after: int | None = None) -> list[str]:
    """Markdown lines: per rule and case set, the goal's misses per level, the worst and
    the cases worse than unrefined, after the run's iterations or `after` of them."""
    levels = sorted({c["level"] for c in cases})
    head = " | ".join(f"over goal at {100 * v:g}% (worst)" for v in levels)
    lines = [f"| cases | rule | {head} | worse than NNWarp | worse than chosen |"]
    lines.append("|---|---|" + "---|" * len(levels) + "---|---|")
    usable = [c for c in cases if c["starts"]]
    for label, subset in (
        (f"all {len(usable)}", usable),
        (
            f"{sum(not c['full'].get('buckles') for c in usable)} that do not buckle",
            [c for c in usable if not c["full"].get("buckles")],
        ),
    ):
        for rule in RULES:
            cells = []
            worse_nn = worse_chosen = 0
            for level in levels:
                errs = [(_error(c, rule, after), c) for c in subset if c["level"] == level]
                if not errs:  # no case of this level in the set (full FEM failed, buckles)
                    cells.append("-")
                    continue
                bound = REFINED_GOAL.get(round(level, 6), 0.05)
                over = sum(e > bound for e, _ in errs)
                e, c = max(errs, key=lambda t: t[0])
                cells.append(f"{over} of {len(errs)} ({100 * e:.2f}%: {c['model']} {c['load']})")
            for c in subset:
                e = _error(c, rule, after)
                worse_nn += c["plain"].get("nnwarp") is not None and e > c["plain"]["nnwarp"]
                worse_chosen += c["plain"].get("chosen") is not None and e > c["plain"]["chosen"]
            cells += [str(worse_nn), str(worse_chosen)]
            lines.append(f"| {label} | {rule} | {' | '.join(cells)} |")
    return lines


def main() -> None:
    """Run the cases and print the rules' table."""
    p = parser(__doc__)
    add_suite_options(p)
    p.add_argument(
        "--iterations", type=count(1), default=10, help="refinement iterations from each start"
    )
    add_json_option(p, "the cases")
    args = p.parse_args()
    cases: list[dict] = []
    report = Figures("refine_starts", args.json, iterations=args.iterations, cases=cases)
    chosen = suite_models(p, models(Path(args.meshes)), args.models)
    t0 = time.perf_counter()
    for model in chosen:
        for load in args.loads:
            for level in args.levels:
                case = trajectories(model, load, level, args.iterations)
                cases.append(case)
                finals = " ".join(f"{k} {100 * s['final']:.2f}%" for k, s in case["starts"].items())
                line = f"{model.name} {load} {100 * level:g}%: {finals}"
                print(line, file=sys.stderr, flush=True)
    print("\n".join(table(cases)))
    for k in (3, 1):
        if k < args.iterations:
            print(f"\nAfter {k} iteration(s):\n")
            print("\n".join(table(cases, k)))
    print(f"\n{len(cases)} cases, {args.iterations} iterations, {time.perf_counter() - t0:.0f} s")
    report.write()


if __name__ == "__main__":
    run(main)
