"""A free-floating bunny dropped on the ground: NNWarp in the frame of a rigid body.

The Stanford bunny (``classic/bunny.off``, shipped in nnwarp), scaled to 1 m and
tetrahedralized, is dropped from 1 m with a small spin onto a ground plane. The tet at
its mass centre is pinned, a rigid-body simulator carries the frame (gravity, bouncing
impulses), and NNWarp with the shipped Neo-Hookean net deforms the body in that frame
(`nnwarp.sim.floating`): no sag in free fall, a squash on each impact. The
frames go to a GIF (the ground drawn as a slab), coloured by the local deformation.

Run: ``python examples/05_bouncing_bunny.py`` (``--quick`` for a small, fast version;
``--frames N``, ``--out DIR``, ``--no-gif``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from nnwarp.mesh.generate import box_beam
from nnwarp.mesh.shipped import mesh_path
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.mesh.tetrahedralize import read_surface, tetrahedralize_surface
from nnwarp.nn.nets import load_shipped_net
from nnwarp.sim.floating import FreeFloatingSimulator
from nnwarp.sim.integrators import ImplicitEuler
from nnwarp.sim.rigid import GroundPlane

BUNNY = mesh_path("classic/bunny.off")
"""The bunny surface: $NNWARP_MESHES/classic/bunny.off, else the copy shipped in nnwarp."""
SIZE = 1.0  # m, the bunny's largest extent
DROP = 1.0  # m, height of its lowest point above the ground at the start (0.1 when quick)
DT = 0.005  # s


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
) -> dict[str, float]:
    """Drop the bunny (or another closed surface); return the figures printed."""
    frames = frames if frames is not None else (50 if quick else 240)
    drop = 0.1 if quick else DROP
    t0 = time.perf_counter()
    mesh = bunny_mesh(quick, Path(surface))
    sim = FreeFloatingSimulator(
        mesh,
        load_shipped_net("neo-hookean"),
        young=5e6,
        poisson=0.35,
        density=1000.0,
        integrator=ImplicitEuler(DT),
        rayleigh=(0.5, 0.002),
        ground=GroundPlane(restitution=0.5, friction=0.3),
        contact_radius=0.15 * SIZE,
        contact_duration=0.02,
    )
    setup = time.perf_counter() - t0
    lift = drop - mesh.X[:, 1].min()
    state = sim.init_state(
        position=sim.centre + np.array([0.0, lift, 0.0]), angular_velocity=(0.4, 0.8, -0.3)
    )
    speeds, deformation, contacts, shown, local = [], [], [], [], []
    lowest = np.inf
    for k in range(frames):
        before = sim.rigid_state(state).velocity[1]
        state = sim.step(state)
        speeds.append((before, sim.rigid_state(state).velocity[1]))
        contacts.append(int(state.aux["contact_count"]))
        deformation.append(float(np.linalg.norm(state.aux["body_u"], axis=1).max()))
        lowest = min(lowest, float(sim.world_positions(state)[:, 1].min()))
        if k % 2 == 1:
            shown.append(state.u)
            local.append(state.aux["body_u"])
    hit = np.flatnonzero(np.asarray(contacts) > 0)
    first = int(hit[0]) if hit.size else frames
    timings = {k: 1e3 * v / sim.steps for k, v in sim.timings.items()}
    result = {
        "nodes": float(mesh.n_nodes),
        "tets": float(mesh.n_tets),
        "setup_s": setup,
        "ms_per_frame": sum(timings.values()),
        "contact_steps": float(hit.size),
        "impact_speed": float(-speeds[first][0]) if hit.size else 0.0,
        "rebound_speed": max((v for _, v in speeds[first:]), default=0.0) if hit.size else 0.0,
        "max_local_u": max(deformation),
        "lowest_node": lowest,
    }
    phases = ", ".join(f"{k} {v:.1f}" for k, v in timings.items())
    print(
        f"bunny: {mesh.n_nodes} nodes, {mesh.n_tets} tets, set-up {setup:.2f} s;"
        f" {frames} frames at {result['ms_per_frame']:.1f} ms/frame ({phases} ms)"
    )
    print(
        f"{hit.size} steps with contact; impact at {result['impact_speed']:.2f} m/s, rebound"
        f" {result['rebound_speed']:.2f} m/s; max local |u| {result['max_local_u']:.3f} m;"
        f" lowest node y = {lowest:+.4f} m"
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
    args = parser.parse_args()
    main(quick=args.quick, out=args.out, frames=args.frames, gif=args.gif, surface=args.mesh)
