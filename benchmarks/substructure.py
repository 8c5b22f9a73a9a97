"""Substructured against full-space NNWarp and linear elasticity, each against full
nonlinear FEM of the whole mesh, on the authors' dragon and armadillo under gravity.

    python benchmarks/substructure.py [--models dragon,armadillo] [--young 1e4,2e3]
        [--frames 30] [--net NAME|FILE] [--render DIR] [--json FILE]

Set-up as benchmarks/runtime.py: the shipped (beam-trained) Neo-Hookean net (--net: another
shipped net or a net file, for both NNWarp rows, e.g. ``neo-hookean-family``), gravity,
nu = 0.3, density 1, implicit Euler with dt = 0.01 s, Rayleigh (0.5, 0.01), from rest;
the reference is `FullSimulator` with the Neo-Hookean material on the same mesh. The
substructured run uses the authors' domains (`SubstructuredSimulator`). Errors are the
relative L2 error of all node displacements, averaged over the frames and at the last
frame; ms per frame is the mean, with each method's step interleaved with the full FEM
step, which leaves the caches cold (the linear step then takes some 80 ms on the dragon
against 6 ms on its own): for speed, see benchmarks/runtime.py. With --render, per
model and stiffness: a GIF of the substructured run and a PNG of the last frame of all
four, coloured by the error against full FEM (needs the render extra).
"""

from __future__ import annotations

import interrupt_guard  # noqa: F401 - first: Ctrl-C in the imports below is one line

# isort: split
import time
from pathlib import Path

import numpy as np

from common import (
    DOMAIN_FILES,
    Figures,
    add_json_option,
    add_models_option,
    count,
    listed,
    load_domains,
    load_model,
    number,
    parser,
    run,
)
from nnwarp.errors import NNWarpError
from nnwarp.evaluate.metrics import relative_l2
from nnwarp.fem.loads import Gravity
from nnwarp.fem.materials import material_by_name
from nnwarp.nn.nets import load_net_by_name_or_path
from nnwarp.sim.full import FullSimulator
from nnwarp.sim.integrators import ImplicitEuler
from nnwarp.sim.linear import LinearSimulator
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.substructure.simulate import SubstructuredSimulator

RAYLEIGH = (0.5, 0.01)
METHODS = ("linear", "nnwarp", "substructured")


def compare(name: str, young: float, frames: int, render: Path | None, net: object) -> dict:
    """The figures of one model and Young's modulus (and its renders under ``render``)
    with NNWarp's ``net`` (an `MLP`)."""
    mesh, anchors = load_model(name)
    domains = load_domains(name, mesh, anchors)
    kw = dict(
        young=young, poisson=0.3, density=1.0, integrator=ImplicitEuler(0.01), rayleigh=RAYLEIGH
    )
    sims = {
        "full": FullSimulator(
            mesh,
            anchors,
            material_by_name("neo-hookean", young, 0.3),
            1.0,
            ImplicitEuler(0.01),
            RAYLEIGH,
        ),
        "linear": LinearSimulator(mesh, anchors, **kw),
        "nnwarp": NNWarpSimulator(mesh, anchors, net, net_dtype=np.float32, **kw),
        "substructured": SubstructuredSimulator(
            mesh, anchors, domains, net, net_dtype=np.float32, **kw
        ),
    }
    f = Gravity().nodal_forces(mesh.X, mesh.node_volumes)
    states = {k: s.init_state() for k, s in sims.items()}
    errors = {k: [] for k in METHODS}
    seconds = dict.fromkeys(sims, 0.0)
    history = {k: [] for k in sims}
    for _ in range(frames):
        for k, s in sims.items():
            t = time.perf_counter()
            states[k] = s.step(states[k], f)
            seconds[k] += time.perf_counter() - t
            if render is not None:
                history[k].append(states[k].u)
        for k in METHODS:
            errors[k].append(relative_l2(states[k].u, states["full"].u))
    radius = mesh.bounding_sphere[1]
    row = {
        "model": name,
        "young": young,
        "frames": frames,
        "domains": domains.n_domains,
        "max_displacement_over_radius": float(
            np.linalg.norm(states["full"].u, axis=1).max() / radius
        ),
        "mean_error": {k: float(np.mean(v)) for k, v in errors.items()},
        "final_error": {k: float(v[-1]) for k, v in errors.items()},
        "frame_ms": {k: 1e3 * v / frames for k, v in seconds.items()},
    }
    if render is not None:
        from nnwarp.render.offscreen import render_gif, render_side_by_side

        render.mkdir(parents=True, exist_ok=True)
        stem = render / f"{name}-E{young:g}"
        row["gif"] = str(
            render_gif(mesh, history["substructured"], f"{stem}-substructured.gif", fps=30)
        )
        row["png"] = str(
            render_side_by_side(
                mesh,
                {"full FEM": states["full"].u, **{k: states[k].u for k in METHODS}},
                f"{stem}-final.png",
                reference="full FEM",
            )
        )
    return row


def main() -> None:
    ap = parser(__doc__)
    add_models_option(ap, "dragon,armadillo", DOMAIN_FILES, "those with the authors' domains: ")
    ap.add_argument(
        "--young",
        type=listed(number(0, strict=True)),
        default="1e4,2e3",
        help="Young's moduli (Pa), comma-separated",
    )
    ap.add_argument("--frames", type=count(1), default=30, help="frames of each run")
    ap.add_argument("--render", default=None, help="write side-by-side GIFs to this folder")
    ap.add_argument(
        "--net",
        default="neo-hookean",
        help="both NNWarp rows' net: a shipped net's name or a net file (default neo-hookean,"
        " the beam-trained one)",
    )
    add_json_option(ap)
    args = ap.parse_args()
    try:
        net = load_net_by_name_or_path(args.net)
    except (NNWarpError, OSError) as exc:
        ap.error(f"--net: {exc}")
    render = Path(args.render) if args.render else None
    if render is not None and render.exists() and not render.is_dir():
        ap.error(f"--render: {render} is a file, not a folder")
    report = Figures("substructure", args.json, rows=[], net=args.net)
    rows = report.rows
    for m in args.models:
        for e in args.young:
            rows.append(compare(m, e, args.frames, render, net))
            r = rows[-1]
            print(
                f"{m} E={e:g}: final error substructured"
                f" {100 * r['final_error']['substructured']:.1f}%",
                flush=True,
            )
    print(
        "| model | E | max disp / r | linear error (final) | full-space NNWarp |"
        " substructured NNWarp | ms/frame (interleaved) linear / NNWarp / substructured / full |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        e, fe, ms = r["mean_error"], r["final_error"], r["frame_ms"]
        print(
            f"| {r['model']} | {r['young']:g} | {r['max_displacement_over_radius']:.3f} |"
            + "".join(f" {100 * e[k]:.1f}% ({100 * fe[k]:.1f}%) |" for k in METHODS)
            + f" {ms['linear']:.1f} / {ms['nnwarp']:.1f} / {ms['substructured']:.1f} /"
            f" {ms['full']:.0f} |"
        )
    report.write()


if __name__ == "__main__":
    run(main)
