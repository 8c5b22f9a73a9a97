"""A free-floating bunny dropped on the ground: NNWarp in the frame of a rigid body,
with the contact model of `nnwarp.contact`.

The Stanford bunny (``classic/bunny.off``, shipped in nnwarp), scaled to 1 m and
tetrahedralized, is dropped from 1 m with a small spin onto a ground plane (a `Plane`
collider, friction 0.5). The tet at its mass centre is pinned, a rigid-body simulator
carries the frame, and NNWarp with the shipped Neo-Hookean net deforms the body in that
frame (`nnwarp.sim.floating`). Contact (`nnwarp.contact.floating`) projects the frame's
velocity out of the plane (restitution 0.3 at impacts, inelastic below twice gravity's
``g dt``), gives the deformation the balanced load of the contact patch, and puts any
node the deformation takes into the plane back on it: it bounces, squashes, comes to
rest and sags on its base. Printed: popping (a node's largest jump in a frame over its
speed times dt), the time to rest (kinetic energy below 1 % of the impact's), the
penetration and the frame cost (with ``--compare``, also without contact). The frames
go to a GIF (the ground drawn as a slab), coloured by the local deformation.

Run: ``python examples/05_bouncing_bunny.py`` (``--quick`` for a small, fast version;
``--frames N``, ``--out DIR``, ``--no-gif``, ``--compare``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from nnwarp.contact.colliders import Plane
from nnwarp.contact.floating import FloatingContactSimulator
from nnwarp.contact.measure import jump_ratio, penetration, rest_time
from nnwarp.errors import ParameterError
from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.shipped import mesh_path
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.mesh.tetrahedralize import read_surface, tetrahedralize_surface
from nnwarp.nn.nets import load_shipped_net
from nnwarp.sim.floating import FreeFloatingSimulator
from nnwarp.sim.integrators import ImplicitEuler

BUNNY = mesh_path("classic/bunny.off")
"""The bunny surface: $NNWARP_MESHES/classic/bunny.off, else the copy shipped in nnwarp."""
SIZE = 1.0  # m, the bunny's largest extent
DROP = 1.0  # m, height of its lowest point above the ground at the start (0.1 when quick)
DT = 0.005  # s
RESTITUTION = 0.3  # of the frame's impacts (0.5: see docs/contact.md, the ear)
FRICTION = 0.5  # Coulomb, bunny on ground
POP_FLOOR = 1e-6  # a frame's displacement below this share of SIZE is no jump


def bunny_mesh(quick: bool, surface: Path = BUNNY) -> TetMesh:
    """The bunny scaled to SIZE with its lowest point at y = 0, tetrahedralized (coarse
    when quick: TetGen without quality refinement)."""
    V, F = read_surface(surface)
    V = (V - V.min(axis=0)) * (SIZE / np.ptp(V, axis=0).max())
    return tetrahedralize_surface((V, F), min_ratio=None if quick else 1.5, name="bunny")


def ground_slab(mesh: TetMesh, depth: float = 0.03) -> TetMesh:
    """A thin box under the scene, for the picture only."""
    c = mesh.bounding_sphere[0]
    return box_beam(
        size=(2.5 * SIZE, depth, 2.0 * SIZE),
        resolution=(1, 1, 1),
        center=(c[0], -depth / 2, c[2]),
        name="ground",
    )


def write_gif(mesh: TetMesh, frames: list[np.ndarray], local: list[np.ndarray], path: Path) -> Path:
    """Render the bunny's world displacements over a ground slab, coloured by |u_local|."""
    from nnwarp.render.offscreen import render_gif

    slab = ground_slab(mesh)
    scene = TetMesh(
        np.concatenate([mesh.X, slab.X]),
        np.concatenate([mesh.tets, slab.tets + mesh.n_nodes]),
        name="scene",
    )
    pad = np.zeros((slab.n_nodes, 3))
    focus = np.array([mesh.bounding_sphere[0][0], 1.0 * SIZE, mesh.bounding_sphere[0][2]])
    direction = np.array([0.3, 0.25, 1.0]) / np.linalg.norm([0.3, 0.25, 1.0])
    camera = (tuple(focus + 5.5 * SIZE * direction), tuple(focus), (0.0, 1.0, 0.0))
    return render_gif(
        scene,
        [np.concatenate([u, pad]) for u in frames],
        path,
        scalars=[
            np.concatenate([np.linalg.norm(ul, axis=1), np.zeros(slab.n_nodes)]) for ul in local
        ],
        fps=1.0 / (2 * DT),
        camera=camera,
        window_size=(320, 240) if len(frames) < 40 else (480, 360),
        label="local |u| (m)",
    )


def main(
    quick: bool = False,
    out: str | Path = "out/examples/05_bouncing_bunny",
    frames: int | None = None,
    gif: bool = True,
    surface: str | Path = BUNNY,
    compare: bool = False,
) -> dict[str, float]:
    """Drop the bunny (or another closed surface); return the figures printed.

    With ``compare`` the same body also flies without any collider, stepped in turn with
    the contact run (so both see the same machine load), for the frame cost without
    contact (``ms_per_frame_free``).
    """
    frames = frames if frames is not None else (120 if quick else 600)
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
        raise ParameterError(f"frames must be a positive integer, got {frames!r}")
    drop = 0.1 if quick else DROP
    t0 = time.perf_counter()
    mesh = bunny_mesh(quick, Path(surface))

    def floating() -> FreeFloatingSimulator:
        return FreeFloatingSimulator(
            mesh,
            load_shipped_net("neo-hookean"),
            young=5e6,
            poisson=0.35,
            density=1000.0,
            integrator=ImplicitEuler(DT),
            rayleigh=(0.5, 0.002),
            contact_radius=0.15 * SIZE,
            contact_duration=0.02,
        )

    ground = Plane(point=(0.0, 0.0, 0.0), normal=(0.0, 1.0, 0.0), friction=FRICTION)
    sim = FloatingContactSimulator(floating(), [ground], restitution=RESTITUTION)
    setup = time.perf_counter() - t0
    lift = drop - mesh.X[:, 1].min()
    start = dict(
        position=sim.centre + np.array([0.0, lift, 0.0]), angular_velocity=(0.4, 0.8, -0.3)
    )
    state = sim.init_state(**start)
    free = floating() if compare else None
    free_state = free.init_state(**start) if free is not None else None
    free_s = 0.0
    x0, v0 = sim.world_positions(state), state.v
    vy, kinetic, deformation, contacts, depth, jumps, shown, local = [], [], [], [], [], [], [], []
    step_s = 0.0
    for k in range(frames):
        tic = time.perf_counter()
        state = sim.step(state)
        step_s += time.perf_counter() - tic
        if free is not None:  # the same body without contact, stepped in turn (A/B)
            tic = time.perf_counter()
            free_state = free.step(free_state)
            free_s += time.perf_counter() - tic
        x1 = sim.world_positions(state)
        vy.append(sim.rigid_state(state).velocity[1])
        kinetic.append(sim.kinetic_energy(state))
        contacts.append(int(state.aux["contact_count"]))
        deformation.append(float(np.linalg.norm(state.aux["body_u"], axis=1).max()))
        depth.append(penetration([ground], x1))
        jumps.append(jump_ratio(x0, x1, v0, state.v, DT, POP_FLOOR * SIZE))
        x0, v0 = x1, state.v
        if k % 2 == 1 or k == frames - 1:  # every other frame, and the last one
            shown.append(state.u)
            local.append(state.aux["body_u"])
    hit = np.flatnonzero(np.asarray(contacts) > 0)
    first = int(hit[0]) if hit.size else frames
    times = DT * np.arange(1, frames + 1)
    impact_ke = kinetic[first - 1] if hit.size else 0.0
    rest = rest_time(times, np.asarray(kinetic), impact_ke) if hit.size else float("inf")
    result = {
        "nodes": float(mesh.n_nodes),
        "tets": float(mesh.n_tets),
        "setup_s": setup,
        "ms_per_frame": 1e3 * step_s / frames,
        "contact_steps": float(hit.size),
        "impact_speed": float(-vy[first - 1]) if hit.size else 0.0,
        "rebound_speed": max(vy[first:], default=0.0) if hit.size else 0.0,
        "impact_ke": float(impact_ke),
        "final_ke": float(kinetic[-1]),
        "rest_time": rest,
        "rest_after_impact": rest - times[first] if hit.size else float("inf"),
        "max_jump_ratio": max(jumps),
        "penetration": max(depth),
        "max_local_u": max(deformation),
        "lowest_node": float(min(sim.world_positions(state)[:, 1].min(), -max(depth))),
    }
    phases = ", ".join(f"{k} {1e3 * v / sim.steps:.1f}" for k, v in sim.timings.items())
    print(
        f"bunny: {mesh.n_nodes} nodes, {mesh.n_tets} tets, set-up {setup:.2f} s;"
        f" {frames} frames at {result['ms_per_frame']:.1f} ms/frame ({phases} ms)"
    )
    print(
        f"{hit.size} steps with contact; impact at {result['impact_speed']:.2f} m/s"
        f" (KE {impact_ke:.1f} J), rebound {result['rebound_speed']:.2f} m/s;"
        f" max local |u| {result['max_local_u']:.3f} m"
    )
    print(
        f"popping: largest jump {result['max_jump_ratio']:.2f} x speed * dt (goal <= 3);"
        f" at rest (KE < 1 % of the impact's) from t = {rest:.2f} s"
        f" ({result['rest_after_impact']:.2f} s after the impact; KE at the end"
        f" {kinetic[-1]:.1e} J); penetration {100 * result['penetration'] / SIZE:.3f} % of"
        " the size (goal <= 1 %)"
    )
    if free is not None:
        result["ms_per_frame_free"] = 1e3 * free_s / frames
        print(
            f"without contact: {result['ms_per_frame_free']:.1f} ms/frame; with contact"
            f" x{result['ms_per_frame'] / result['ms_per_frame_free']:.2f} (goal <= 2)"
        )
    if gif:
        path = write_gif(mesh, shown, local, Path(out) / "bouncing_bunny.gif")
        print(f"wrote {path}")
    return result


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="coarse mesh, few frames")
    parser.add_argument("--frames", type=int, default=None, help="number of steps")
    parser.add_argument("--out", default="out/examples/05_bouncing_bunny", help="output folder")
    parser.add_argument("--no-gif", dest="gif", action="store_false", help="skip the GIF")
    parser.add_argument("--mesh", default=BUNNY, help="closed surface to drop")
    parser.add_argument(
        "--compare", action="store_true", help="also time the same frames without contact"
    )
    args = parser.parse_args()
    if args.frames is not None and args.frames < 1:
        parser.error(f"--frames must be a positive integer, got {args.frames}")
    main(
        quick=args.quick,
        out=args.out,
        frames=args.frames,
        gif=args.gif,
        surface=args.mesh,
        compare=args.compare,
    )
