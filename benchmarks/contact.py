"""Contact figures (issue 22): the soft beam of the scenes beam_on_plane, beam_on_sphere
and beam_on_box (examples/scenes) under linear, NNWarp and full FEM with the same contact
model, and two bodies in contact (beam_on_slab: the beam onto a soft pad; beam_on_beam:
onto a stiffer beam of its own width). ``--cube``: a free cube at rest on a frictionless
floor under each contact response, against the static Signorini solution; ``--model``:
the authors' dragon or armadillo sagging onto a floor under each response.

    python benchmarks/contact.py [--scenes plane,sphere,box,slab] [--resolution 24,4,4]
        [--frames 600] [--timing-frames 100] [--friction MU] [--young E]
        [--response compliance|projection] [--json FILE]
    python benchmarks/contact.py --cube [--json FILE]
    python benchmarks/contact.py --model dragon --frames 100 [--young 3e3] [--json FILE]

For each scene and method: the deepest penetration of any node after any step (the
issue's measure, relative to the beam's length; with two bodies, into the other body),
the deepest one the correction removed within a step, the settled kinetic energy, the
colliders' reaction at the end (the sum of the contact forces, N: one body on static
colliders under the default ``--response compliance``, `nnwarp.contact.compliance`), the
frame cost with contact and without it (a fresh simulator of the same set-up, or each
body's, stepped without contact), each the median over the frames after the first
`WARMUP_FRAMES` (a fresh simulator's first frames compile and probe its kernels: 70 ms
against 0.4), the settled pose's relative L2 displacement error against full FEM's
(with two bodies also per body), and the largest |z| of full FEM's pose (with two
bodies, of the first body, and of each method's pose beside it): the beams lie in z in
[-0.5, 0.5] and should stay there.

    OPENBLAS_NUM_THREADS=1 python benchmarks/contact.py --resolution 24,4,4 --frames 600 \\
        --json out/contact.json
    OPENBLAS_NUM_THREADS=1 python benchmarks/contact.py --scenes slab,beam --frames 300
"""

from __future__ import annotations

import interrupt_guard  # noqa: F401 - first: Ctrl-C in the imports below is one line

# isort: split
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from common import (
    Figures,
    add_json_option,
    count,
    listed,
    load_model,
    names,
    number,
    parser,
    run,
)
from nnwarp.contact.bodies import MultiBodySimulator
from nnwarp.contact.colliders import Plane
from nnwarp.contact.measure import static_on_floor
from nnwarp.contact.simulator import RESPONSES, ContactSimulator
from nnwarp.evaluate.bench import WARMUP_FRAMES
from nnwarp.mesh.generate import box_beam
from nnwarp.scene import Scene, build_simulator, scene_setup
from nnwarp.sim.registry import build
from nnwarp.sim.run import run_simulation
from nnwarp.sim.setup import Body, Setup, Stepping

SCENES = Path(__file__).resolve().parents[1] / "examples" / "scenes"
METHODS = ("linear", "nnwarp", "full")
KNOWN = sorted(p.stem.removeprefix("beam_on_") for p in SCENES.glob("beam_on_*.toml"))
"""--scenes: the ``beam_on_<name>.toml`` scenes."""


def steady_ms(seconds: list[float], warmup: int = WARMUP_FRAMES) -> float:
    """Median frame time in ms of a run's per-frame seconds after its ``warmup`` first
    frames (all of them where the run is no longer)."""
    steady = seconds[warmup:] if len(seconds) > warmup else seconds
    return 1e3 * float(np.median(steady))


def measure(
    name: str,
    resolution: list[int],
    frames: int,
    timing_frames: int,
    friction: float | None,
    young: float | None = None,
    out: dict | None = None,
    response: str = "compliance",
) -> dict[str, dict[str, float]]:
    """The figures of one scene (``beam_on_<name>.toml``), per method, in ``out`` (a new
    dict where None; each method's row as it is done); ``young`` replaces the scene's
    Young's modulus, ``response`` the simulators' (`nnwarp.contact.simulator.RESPONSES`)."""
    out = {} if out is None else out
    scene = Scene.from_toml(SCENES / f"beam_on_{name}.toml").with_overrides(resolution=resolution)
    if scene.bodies:
        return measure_bodies(name, scene, frames, timing_frames, friction, young, out, response)
    if young is not None:
        scene = scene.with_overrides(young=young)
    specs = scene.colliders
    if friction is not None:
        specs = tuple(replace(s, friction=friction) for s in specs)
    colliders = [s.build(scene.resolve) for s in specs]
    setup = scene_setup(scene)
    X = setup.mesh.X
    length = float(np.ptp(X, axis=0).max())
    f = setup.forces()
    poses = {}
    for method in METHODS:
        sim = ContactSimulator(build(method, setup), colliders, response=response)
        worst = [0.0]

        def after_step(k, before, new, forces, worst=worst):
            x = X + new.u
            depth = max(-float(c.signed_distance(x)[0].min()) for c in colliders)
            worst[0] = max(worst[0], depth)

        t0 = time.perf_counter()
        r = run_simulation(sim, f, frames, after_step=after_step)
        wall = time.perf_counter() - t0
        free = run_simulation(build(method, setup), f, WARMUP_FRAMES + timing_frames)
        poses[method] = r.state.u
        out[method] = {
            "penetration": worst[0] / length,
            "depth_removed": sim.max_depth / length,
            "contact_nodes": int(sim.last.nodes.size),
            "reaction_N": (
                sim.compliant.forces.sum(axis=0).tolist() if sim.compliant is not None else None
            ),
            "kinetic_energy_end": float(r.kinetic_energy[-1]),
            "ms_with_contact": steady_ms(r.seconds),
            "ms_without": steady_ms(free.seconds),
            "seconds": wall,
        }
        print(name, method, json.dumps(out[method]), flush=True)
    ref = poses["full"]
    for method in METHODS:
        error = float(np.linalg.norm(poses[method] - ref) / np.linalg.norm(ref))
        out[method]["error_vs_full"] = error
        out[method]["full_out_of_plane"] = float(np.abs((X + ref)[:, 2]).max())
    return out


def ipctk_check(built, u: np.ndarray) -> dict[str, float]:
    """The IPC Toolkit's exact edge-triangle test on the bodies' surfaces at a pose: does
    it find them intersecting, and after lifting the first (upper) body by how much of
    the beam's length (1e-8 ... 1e-3) not any more; its cost and that of its broad phase
    (`ipctk.Candidates`), against one `MultiBodySimulator` narrow phase of a pair."""
    try:
        import ipctk
    except ImportError:
        return {}
    sim = built.simulator
    X = built.mesh.X
    F = np.vstack([p.surface[p.faces] + p.rows.start for p in sim.parts])
    used = np.unique(F)
    remap = np.full(len(X), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    mesh = ipctk.CollisionMesh(X[used], ipctk.edges(remap[F]), remap[F])
    V = (X + u)[used]
    length = float(np.ptp(built.bodies[0].mesh.X, axis=0).max())
    t0 = time.perf_counter()
    hit = bool(ipctk.has_intersections(mesh, V))
    t1 = time.perf_counter()
    ipctk.Candidates().build(mesh, V, 0.01 * length)
    t2 = time.perf_counter()
    x = [p.X + u[p.rows] for p in sim.parts]
    sim._hits(0, 1, x)
    t3 = time.perf_counter()
    clear = None
    upper = used < sim.parts[0].rows.stop
    for lift in (1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3):
        W = V.copy()
        W[upper, 1] += lift * length
        if not ipctk.has_intersections(mesh, W):
            clear = lift
            break
    return {
        "ipctk_intersecting": hit,
        "ipctk_clear_after_lift": clear,
        "ms_ipctk_has_intersections": 1e3 * (t1 - t0),
        "ms_ipctk_candidates": 1e3 * (t2 - t1),
        "ms_narrow_phase_pair": 1e3 * (t3 - t2),
    }


def measure_bodies(
    name: str,
    scene: Scene,
    frames: int,
    timing_frames: int,
    friction: float | None,
    young: float | None,
    out: dict,
    response: str = "compliance",
) -> dict[str, dict[str, float]]:
    """`measure` of a scene with ``[[bodies]]`` (`nnwarp.contact.bodies`), into ``out``."""
    poses = {}
    for method in METHODS:
        built = build_simulator(scene.with_overrides(method=method, young=young))
        sim = built.simulator
        if response != "compliance":  # the scene's simulator again, with that response
            sim = MultiBodySimulator(
                [p.sim for p in sim.parts],
                [b.body.density for b in built.bodies],
                sim.colliders,
                list(sim.friction),
                names=sim.names,
                response=response,
            )
            built = replace(built, simulator=sim)
        if friction is not None:
            sim.friction[:] = friction
        first = built.bodies[0].mesh
        length = float(np.ptp(first.X, axis=0).max())
        worst = [0.0]

        def after_step(k, before, new, forces, sim=sim, worst=worst):
            worst[0] = max(worst[0], sim.penetration(new))

        t0 = time.perf_counter()
        r = run_simulation(sim, built.forces, frames, after_step=after_step)
        wall = time.perf_counter() - t0
        alone = [  # (each part's simulator was stepped above: warm)
            steady_ms(run_simulation(p.sim, built.forces[p.rows], timing_frames).seconds, 0)
            for p in sim.parts
        ]
        poses[method] = r.state.u
        out[method] = {
            "penetration": worst[0] / length,
            "depth_removed": sim.max_depth / length,
            "contact_steps": int(sim.contact_steps),
            "kinetic_energy_end": float(r.kinetic_energy[-1]),
            "ms_with_contact": steady_ms(r.seconds),
            "ms_without": float(sum(alone)),
            "seconds": wall,
        }
        out[method] |= ipctk_check(built, r.state.u)
        print(name, method, json.dumps(out[method]), flush=True)
        X, rows = built.mesh.X, [p.rows for p in sim.parts]
    ref = poses["full"]
    for method in METHODS:
        u = poses[method]
        out[method]["error_vs_full"] = float(np.linalg.norm(u - ref) / np.linalg.norm(ref))
        for k, r in enumerate(rows):
            out[method][f"error_vs_full_body{k + 1}"] = float(
                np.linalg.norm(u[r] - ref[r]) / np.linalg.norm(ref[r])
            )
        out[method]["full_out_of_plane"] = float(np.abs((X + ref)[rows[0], 2]).max())
        out[method]["out_of_plane"] = float(np.abs((X + u)[rows[0], 2]).max())
    return out


CUBE_SIDE = 0.2
"""The resting cube of `resting_cube`: 0.2 m, E = 1e5 Pa, 1000 kg/m^3, no anchors."""


def resting_cube(cells: int, method: str, response: str, frames: int) -> dict[str, float]:
    """A free cube (`CUBE_SIDE`, ``cells``^3 cells) set on the frictionless floor y = 0,
    ``frames`` frames at dt 0.01 with Rayleigh (4, 0.01): its top's mean sag over the
    static Signorini sag with its whole base on the floor (`static_on_floor`: linear
    elasticity's, and the method's own for full FEM), the floor's reaction over the weight
    (the compliance only) and the kinetic energy at the end."""
    mesh = box_beam((CUBE_SIDE,) * 3, (cells,) * 3, (0.0, CUBE_SIDE / 2, 0.0))
    body = Body(mesh, np.zeros(0, dtype=np.int64), young=1e5, density=1000.0)
    setup = Setup(body, Stepping(dt=0.01, rayleigh=(4.0, 0.01)))
    sim = ContactSimulator(build(method, setup), [Plane([0, 0, 0], [0, 1, 0])], response=response)
    r = run_simulation(sim, setup.forces(), frames)
    top = mesh.X[:, 1] > CUBE_SIDE - 1e-9
    base = np.flatnonzero(mesh.X[:, 1] < 1e-9)
    sag = float(r.state.u[top, 1].mean())
    static = static_on_floor(setup, base)[top, 1].mean()
    own = static_on_floor(setup, base, method="full")[top, 1].mean() if method == "full" else static
    weight = float(-setup.forces()[:, 1].sum())
    reaction = sim.compliant.forces[:, 1].sum() / weight if sim.compliant is not None else None
    return {
        "sag_over_static": sag / float(static),
        "sag_over_own_static": sag / float(own),
        "reaction_over_weight": reaction,
        "kinetic_energy_end": float(r.kinetic_energy[-1]),
    }


def model_on_floor(model: str, response: str | None, frames: int, young: float) -> dict:
    """One of the authors' models (`load_model`, its anchors) under gravity, NNWarp,
    sagging onto the plane 0.2 % of its size below its lowest node (``response`` None: no
    collider): the median step in contact and out of it, the slowest step, the most
    contacts, and how far the lowest node and the lowest boundary node end below the
    floor (in units of the size; the projection moves boundary nodes only)."""
    mesh, anchors = load_model(model)
    X = mesh.X
    size = float(np.linalg.norm(np.ptp(X, axis=0)))
    setup = Setup(Body(mesh, anchors, young=young))
    sim = build("nnwarp", setup)
    floor = float(X[:, 1].min()) - 0.002 * size
    if response is not None:
        plane = Plane([0, floor, 0], [0, 1, 0], friction=0.5)
        sim = ContactSimulator(sim, [plane], response=response)
    f, state, seconds, contacts = setup.forces(), sim.init_state(), [], []
    for _ in range(frames):
        t0 = time.perf_counter()
        state = sim.step(state, f)
        seconds.append(time.perf_counter() - t0)
        contacts.append(sim.last.nodes.size if response is not None else 0)
    ms, touching = 1e3 * np.array(seconds), np.array(contacts) > 0
    x = X + state.u
    boundary = np.asarray(mesh.boundary_nodes)
    return {
        "ms_in_contact": float(np.median(ms[touching])) if touching.any() else None,
        "ms_steady": float(np.median(ms[WARMUP_FRAMES:])),
        "ms_slowest": float(ms.max()),
        "contacts_max": int(max(contacts)),
        "lowest_below_floor": (floor - float(x[:, 1].min())) / size,
        "lowest_boundary_below_floor": (floor - float(x[boundary, 1].min())) / size,
    }


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument(
        "--resolution",
        type=listed(count(1), 3),
        default="24,4,4",
        help="beam cells nx,ny,nz, e.g. 12,2,2",
    )
    ap.add_argument("--frames", type=count(1), default=600, help="frames of each run")
    ap.add_argument(
        "--timing-frames", type=count(1), default=100, help="frames timed without contact"
    )
    ap.add_argument("--friction", type=number(0), default=None, help="replace the scenes' mu")
    ap.add_argument(
        "--scenes",
        type=names(KNOWN, "scene"),
        default="plane,sphere,box,slab",
        help=f"beam_on_<name>.toml, comma-separated, from {', '.join(KNOWN)}",
    )
    ap.add_argument(
        "--young", type=number(0, strict=True), default=None, help="replace the scenes' E (Pa)"
    )
    ap.add_argument(
        "--response",
        choices=RESPONSES,
        default=RESPONSES[0],
        help="the contact correction (ContactSimulator, MultiBodySimulator)",
    )
    ap.add_argument(
        "--cube",
        action="store_true",
        help="measure the resting cube (resting_cube) under both responses instead of scenes",
    )
    ap.add_argument(
        "--model",
        choices=("dragon", "armadillo"),
        default=None,
        help="measure the model sagging onto a floor (model_on_floor) under both responses"
        " and with no collider, instead of scenes",
    )
    add_json_option(ap)
    args = ap.parse_args()
    results: dict[str, dict] = {}
    report = Figures("contact", args.json, args=vars(args), results=results)
    if args.model:
        for response in (*RESPONSES, None):
            row = model_on_floor(args.model, response, args.frames, args.young or 3e3)
            results[f"{args.model} {response or 'no collider'}"] = row
            print(f"{args.model} {response or 'no collider'}: {json.dumps(row)}", flush=True)
        report.write()
        return
    if args.cube:
        for method in ("linear", "corotational", "full"):
            for cells in (2, 4):
                for response in RESPONSES:
                    row = resting_cube(cells, method, response, 300)
                    results[f"cube {method} {cells} {response}"] = row
                    reaction = row["reaction_over_weight"]
                    print(
                        f"cube {cells}^3 {method:12s} {response:10s} sag / static"
                        f" {row['sag_over_static']:.4f} (its own {row['sag_over_own_static']:.4f})"
                        f"  reaction / weight"
                        f" {'-' if reaction is None else f'{reaction:.6f}'}"
                        f"  KE end {row['kinetic_energy_end']:.1e}",
                        flush=True,
                    )
        report.write()
        return
    for name in args.scenes:
        results[name] = {}  # each method's row as it is done (the Ctrl-C figures)
        measure(
            name,
            args.resolution,
            args.frames,
            args.timing_frames,
            args.friction,
            args.young,
            results[name],
            args.response,
        )
    for name, rows in results.items():
        for method, row in rows.items():
            z = f"  full |z| max {row['full_out_of_plane']:.3f}"
            if "out_of_plane" in row:  # two bodies: also this method's, of the first body
                z = f"  |z| max {row['out_of_plane']:.3f} ({z.strip()})"
            print(
                f"{name:6s} {method:7s} penetration {100 * row['penetration']:.3f} % L"
                f"  removed {100 * row['depth_removed']:.2f} % L"
                f"  error vs full {100 * row['error_vs_full']:.1f} %"
                f"  frame {row['ms_with_contact']:.2f} ms (without {row['ms_without']:.2f} ms)"
                f"  KE end {row['kinetic_energy_end']:.1e}"
                + "".join(
                    f"  body {k[len('error_vs_full_body') :]} {100 * v:.1f} %"
                    for k, v in row.items()
                    if k.startswith("error_vs_full_body")
                )
                + z
            )
    report.write()


if __name__ == "__main__":
    run(main)
