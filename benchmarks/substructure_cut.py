"""What cutting a model into domains costs, with the frames fitted and with exact frames.

    python benchmarks/substructure_cut.py [--models dragon,armadillo] [--steps 150]
        [--json FILE]

The net is zero, so NNWarp is force-rotated linear elasticity, and the reference is the
same model uncut (`NNWarpSimulator`): what is left is the substructuring alone. Gravity
from rest, E = 1e4, nu = 0.3, density 1, implicit Euler dt 0.01 s, heavy Rayleigh
damping (4, 0.01), `--steps` steps (near equilibrium). Two substructured runs on the
authors' domains:

- fitted: the `SubstructuredSimulator` as it is, each child's frame fitted to where its
  parent put the interface and band (`InterfaceFit`);
- exact frames: each child's frame fitted once to where the *uncut* model puts the same
  nodes, and held (`OracleFrames`).

The relative L2 error against the uncut model is printed in all and per domain depth
(a node counts at the smallest depth of the domains holding it). What the exact frames
remove is the frames' share of the error; what stays comes from the domains' own
solutions (the parent's interface loaded by a rigid patch load instead of the child's
material, the child clamped rigidly at its base).
"""

from __future__ import annotations

import interrupt_guard  # noqa: F401 - first: Ctrl-C in the imports below is one line

# isort: split
import numpy as np

from common import (
    DOMAIN_FILES,
    Figures,
    add_json_option,
    add_models_option,
    count,
    load_domains,
    load_model,
    parser,
    run,
)
from nnwarp.fem.loads import Gravity
from nnwarp.nn.mlp import MLP
from nnwarp.sim.integrators import ImplicitEuler
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.substructure.simulate import SubstructuredSimulator

SETUP = dict(young=1e4, poisson=0.3, density=1.0, rayleigh=(4.0, 0.01))


def zero_net() -> MLP:
    """A 7 -> 3 net whose output is exactly zero (NNWarp is then the linear step)."""
    rng = np.random.default_rng(0)
    return MLP(
        weights=(rng.normal(size=(8, 7)), np.zeros((3, 8))),
        biases=(np.zeros(8), np.zeros(3)),
        x_mean=np.zeros(7),
        x_std=np.ones(7),
        y_mean=np.zeros(3),
        y_std=np.ones(3),
    )


class OracleFrames(SubstructuredSimulator):
    """`SubstructuredSimulator` whose child frames are given and held (`frames`: domain ->
    (R (3,3), q (3,))) instead of fitted each step."""

    frames: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def place(self, u_local: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple]:
        st, d = self.stacked, self.domains.n_domains
        x = self.rest_offset + u_local
        rotation = np.tile(np.eye(3), (d, 1, 1))
        origin = np.zeros((d, 3))
        for k in self.children:
            rotation[k], origin[k] = self.frames[k]
            x[st.slices[k]] = origin[k] + x[st.slices[k]] @ rotation[k].T
        return x[st.owner_copy] - self.mesh.X, x, (rotation, origin)


def cut(name: str, steps: int) -> dict:
    """The errors of one model's two substructured runs against the uncut model."""
    mesh, anchors = load_model(name)
    domains = load_domains(name, mesh, anchors)
    net = zero_net()
    kw = dict(SETUP, integrator=ImplicitEuler(0.01))
    f = Gravity().nodal_forces(mesh.X, mesh.node_volumes)

    def settle(sim: object) -> np.ndarray:
        state = sim.init_state()
        for _ in range(steps):
            state = sim.step(state, f)
        return state.u

    uncut = settle(NNWarpSimulator(mesh, anchors, net, **kw))
    depth = np.full(mesh.n_nodes, domains.n_domains)
    for k in range(domains.n_domains):
        nodes = domains.domain_nodes(k)
        depth[nodes] = np.minimum(depth[nodes], domains.depth[k])

    def errors(u: np.ndarray) -> dict:
        out = {"all": float(np.linalg.norm(u - uncut) / np.linalg.norm(uncut))}
        for level in range(int(domains.depth.max()) + 1):
            m = depth == level
            out[f"depth {level}"] = float(np.linalg.norm((u - uncut)[m]) / np.linalg.norm(uncut[m]))
        return out

    fitted = SubstructuredSimulator(mesh, anchors, domains, net, **kw)
    exact = OracleFrames(mesh, anchors, domains, net, **kw)
    exact.frames = {
        k: exact.frame_fits[k](mesh.X[exact.frame_nodes[k]] + uncut[exact.frame_nodes[k]])
        for k in exact.children
    }
    return {
        "model": name,
        "domains": domains.n_domains,
        "steps": steps,
        "fitted": errors(settle(fitted)),
        "exact_frames": errors(settle(exact)),
    }


def main() -> None:
    ap = parser(__doc__)
    add_models_option(ap, "dragon,armadillo", DOMAIN_FILES, "those with the authors' domains: ")
    ap.add_argument("--steps", type=count(1), default=150, help="steps of each run")
    add_json_option(ap)
    args = ap.parse_args()
    report = Figures("substructure_cut", args.json, rows=[])
    for m in args.models:
        report.rows.append(cut(m, args.steps))
        r = report.rows[-1]
        keys = list(r["fitted"])
        print(f"\n**{r['model']}** ({r['domains']} domains, {r['steps']} steps): error vs uncut")
        print("| frames | " + " | ".join(keys) + " |")
        print("|---|" + "---|" * len(keys))
        for label, key in (("fitted", "fitted"), ("exact", "exact_frames")):
            cells = " | ".join(f"{100 * r[key][k]:.1f}%" for k in keys)
            print(f"| {label} | {cells} |", flush=True)
    report.write()


if __name__ == "__main__":
    run(main)
