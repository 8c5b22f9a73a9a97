"""How far a per-node warp can go: the best net of the paper's 7 features fitted to the
generalization suite's own cases, against the shipped family net on the same cases.

Per case that does not buckle (`nnwarp.evaluate.generalization.run_case` with the
linear, rotated and family rows: full FEM's equilibrium u*, linear's pose and the fixed
point a of Eq. 6 that static NNWarp warps), the network inputs x(a) and the aligned
target Q (u* - a) / r give what a correction must be (`nnwarp.nn.warp`). One net per
size is fitted to all cases pooled, in the runtime's own form

    u_g = a + r Q^T s (g(x) - g(x_0)),    s = max(|a|/r, RELATIVE_FLOOR),

minimizing sum over cases of (||u_g - u*|| / ||u_lin - u*||)^2, the issue's ratio to
linear's error. Trained on the very cases it is scored on, the fit bounds what any
training set can give a net of that size and these features: where it is above 1/3 of
linear's error, no NNWarp net of that size meets the issue's unrefined goal on that
case, whatever it was trained on. Printed per row (the shipped family net's pose of the
suite, repaired; rotated, no net; each ``--nets`` file's warp of the same a, before
the repair of inverted elements; each fitted size): the cases above linear, above 1/3
of it, the median ratio and the worst cases. The fit is Adam's local optimum, so the
best net of a size can only be better than it by what more steps would still find
(``--steps``). ``--base linear`` fits a warp of the linear pose K^-1 f instead of the
fixed point (a warp the runtime does not make: the bound of that variant).

    python benchmarks/warp_ceiling.py [--models "beam shape,table"] [--loads gravity,+x,...]
        [--levels 0.05,0.1,0.25] [--hidden 16x16,64x64x64] [--steps 20000]
        [--batch 8192] [--nets FILE,...] [--base rotated|linear] [--threads 2]
        [--meshes DIR] [--json FILE]

--models names models or groups of the suite (`nnwarp.evaluate.generalization.models`,
read from --meshes: the folder holding nnwarp-authors/ and classic/); --loads names
`LOADS`; --levels are linear elasticity's largest displacement as a share of the
model's diagonal (each > 0); --hidden gives each size's hidden widths joined by x.
"""

from __future__ import annotations

import interrupt_guard  # noqa: F401 - first: Ctrl-C in the imports below is one line

# isort: split
import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from common import Figures, add_json_option, add_suite_options, count, parser, run, suite_models
from nnwarp.evaluate.compare import CompareConfig, build_simulator
from nnwarp.evaluate.generalization import load_field, models, run_case
from nnwarp.evaluate.metrics import relative_l2
from nnwarp.nn.netfile import load_net
from nnwarp.nn.train import TorchMLP
from nnwarp.nn.warp import RELATIVE_FLOOR, WarpFrame


def sizes(text: str) -> list[tuple[int, ...]]:
    """An argparse type: comma-separated net sizes, each hidden widths >= 1 joined by x
    (``16x16,64x64x64``)."""
    width = count(1)
    out = []
    for size in (t.strip() for t in text.split(",")):
        if not size:
            continue
        try:
            out.append(tuple(width(h) for h in size.split("x")))
        except argparse.ArgumentTypeError as exc:
            raise argparse.ArgumentTypeError(f"size {size!r}: {exc}") from None
    if not out:
        raise argparse.ArgumentTypeError("give at least one size, e.g. 16x16")
    return out


def case_arrays(model, load: str, level: float, base: str = "rotated") -> dict | None:
    """One case's fitting arrays, or None where full FEM failed or the load buckles it:
    x (n,7), Q (n,3,3), a (the ``base`` row's pose: "rotated", Eq. 6's fixed point, or
    "linear", K^-1 f), target (n,3) Q (u* - a) / r, u* (n,3), the `WarpFrame`, and the
    linear, rotated and family rows' errors."""
    row = run_case(model, load, level, ("linear", "rotated", "family"))
    if not row["full"]["ok"] or row["full"]["buckles"]:
        return None
    u_full, a = row["poses"]["full"], row["poses"][base]
    frame = WarpFrame(model.mesh, model.anchors)
    field = load_field(load, model.mesh)
    x, Q = frame.inputs(a, frame.static(field, 0.3))
    target = frame.aligned_target(Q, a, u_full)
    errors = {k: row["methods"][k]["error"] for k in ("linear", "rotated", "family")}
    name = f"{model.name} {load} {100 * level:g}%"
    return {
        "name": name,
        "x": x,
        "Q": Q,
        "a": a,
        "target": target,
        "full": u_full,
        "frame": frame,
        "errors": errors,
        "set_up": (model, field, row["young"]),
    }


def warped_error(case: dict, net: object) -> float:
    """The error of a net's warp of the case's fixed point a (NNWarp's static pose
    before the repair of inverted elements), relative to full FEM."""
    model, field, young = case["set_up"]
    config = CompareConfig(material="neo-hookean", young=young, poisson=0.3, net_dtype="float64")
    sim = build_simulator("nnwarp", model.mesh, model.anchors, config, net)
    sim.set_field(field)
    return relative_l2(sim.warp(case["a"]), case["full"])


def fit(
    cases: list[dict], hidden: tuple[int, ...], steps: int, batch: int, seed: int = 0
) -> list[float]:
    """Fit one net of the given hidden widths to all cases pooled (module docstring);
    returns each case's fitted error relative to full FEM."""
    torch.manual_seed(seed)
    x = np.concatenate([c["x"] for c in cases])
    x0 = x.copy()
    x0[:, :2] = 0.0  # |a| = |w| = 0: the runtime's zero-displacement reference
    target = np.concatenate([c["target"] for c in cases])
    weight = np.concatenate(
        [
            np.full(
                len(c["x"]),
                c["frame"].radius ** 2 / (np.sum(c["full"] ** 2) * c["errors"]["linear"] ** 2),
            )
            for c in cases
        ]
    )
    f32 = torch.float32
    tensor = lambda v: torch.as_tensor(np.asarray(v, dtype=np.float32))  # noqa: E731
    X, X0, T, W = tensor(x), tensor(x0), tensor(target), tensor(weight)[:, None]
    S = tensor(np.maximum(x[:, 0], RELATIVE_FLOOR))[:, None]
    # outputs standardized like the library's training: the core fits O(1) numbers
    y_std = np.std(target / np.maximum(x[:, :1], RELATIVE_FLOOR), axis=0) + 1e-12
    net = TorchMLP(
        (x.shape[1], *hidden, 3),
        "tanh",
        x.mean(0),
        x.std(0) + 1e-6,
        np.zeros(3),
        y_std,
        dtype=f32,
    )
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    scale = len(X) / (batch * len(cases))
    for _ in range(steps):
        b = torch.randint(0, len(X), (batch,))
        y = S[b] * (net(X[b]) - net(X0[b]))
        loss = (W[b] * (y - T[b]) ** 2).sum() * scale
        opt.zero_grad()
        loss.backward()
        opt.step()
        schedule.step()
    with torch.no_grad():
        Y = (S * (net(X) - net(X0))).double().numpy()
    out, start = [], 0
    for c in cases:
        y = Y[start : start + len(c["x"])]
        start += len(c["x"])
        out.append(relative_l2(c["frame"].warp(c["Q"], c["a"], y), c["full"]))
    return out


def summary_line(label: str, ratios: list[float], labels: list[str]) -> str:
    """A markdown row: cases above linear, above 1/3 of it, median ratio, worst three."""
    r = np.asarray(ratios)
    worst = ", ".join(f"{labels[i]} {r[i]:.2f}" for i in np.argsort(r)[::-1][:3])
    return (
        f"| {label} | {len(r)} | {int(np.sum(r > 1))} | {int(np.sum(r > 1 / 3))} |"
        f" {np.median(r):.3f} | {worst} |"
    )


def main() -> None:
    """Run the cases, fit each size and print the table."""
    p = parser(__doc__)
    add_suite_options(p)
    p.add_argument(
        "--hidden", type=sizes, default="16x16,64x64x64", help="net sizes, comma-separated"
    )
    p.add_argument("--steps", type=count(1), default=20000, help="Adam steps of each fit")
    p.add_argument("--batch", type=count(1), default=8192, help="nodes a step")
    p.add_argument(
        "--nets", default="", help="net files (nnwarp train) whose warps of a to score too"
    )
    p.add_argument(
        "--base",
        choices=("rotated", "linear"),
        default="rotated",
        help="the pose a the fitted warp corrects: Eq. 6's fixed point (NNWarp's), or K^-1 f",
    )
    p.add_argument("--threads", type=count(1), default=2, help="torch threads")
    add_json_option(p, "the cases' errors")
    args = p.parse_args()
    cases: list[dict] = []
    skipped: list[str] = []
    rows: dict[str, list[float]] = {}  # the nets' and fits' rows, once computed
    seconds: dict[str, float] = {}
    t_cases = [0.0]

    def table() -> dict[str, list[float]]:
        return {
            "family (shipped, trained on the family)": [c["errors"]["family"] for c in cases],
            "rotated (no net)": [c["errors"]["rotated"] for c in cases],
            **rows,
        }

    def scored() -> list[dict]:
        done = table()
        return [
            {
                "name": c["name"],
                "linear": c["errors"]["linear"],
                **{k: v[i] for k, v in done.items() if i < len(v)},
            }
            for i, c in enumerate(cases)
        ]

    report = Figures(
        "warp_ceiling",
        args.json,
        base=args.base,
        steps=args.steps,
        batch=args.batch,
        skipped=skipped,
        seconds=lambda: {"cases": t_cases[0], "fits": seconds},
        cases=scored,
        done=lambda: bool(cases or skipped),
    )
    nets = {  # read before the cases: a bad file is an error now, not after them
        path: load_net(path, expect_material="neo-hookean")
        for path in (t.strip() for t in args.nets.split(","))
        if path
    }
    torch.set_num_threads(args.threads)
    chosen = suite_models(p, models(Path(args.meshes)), args.models)
    t0 = time.perf_counter()
    for model in chosen:
        for load in args.loads:
            for level in args.levels:
                case = case_arrays(model, load, level, args.base)
                label = f"{model.name} {load} {100 * level:g}%"
                if case is None:
                    skipped.append(label)
                else:
                    cases.append(case)
                print(
                    label,
                    "skipped (buckles or fails)" if case is None else "",
                    file=sys.stderr,
                    flush=True,
                )
    t_cases[0] = time.perf_counter() - t0
    if not cases:
        print(f"no case to fit: all {len(skipped)} buckle or fail", file=sys.stderr)
        report.write()
        return
    labels = [c["name"] for c in cases]
    linear = [c["errors"]["linear"] for c in cases]
    for path, net in nets.items():
        rows[f"{Path(path).name}: its warp of a"] = [warped_error(c, net) for c in cases]
    for hidden in args.hidden:
        size = "x".join(map(str, hidden))
        t1 = time.perf_counter()
        rows[f"{size} fitted to these cases"] = fit(cases, hidden, args.steps, args.batch)
        seconds[size] = time.perf_counter() - t1
        print(f"fitted {size} in {seconds[size]:.0f} s", file=sys.stderr, flush=True)
    print(
        "| row | cases | above linear | above 1/3 of linear | median error / linear's |"
        " worst (error / linear's) |"
    )
    print("|---|---|---|---|---|---|")
    for label, errors in table().items():
        ratios = [e / lin for e, lin in zip(errors, linear, strict=True)]
        print(summary_line(label, ratios, labels))
    print(
        f"\n{len(cases)} cases ({len(skipped)} skipped: buckle or fail), cases"
        f" {t_cases[0]:.0f} s, fits " + ", ".join(f"{k} {v:.0f} s" for k, v in seconds.items())
    )
    report.write()


if __name__ == "__main__":
    run(main)
