"""`nnwarp demo`: NNWarp with the shipped Neo-Hookean net against full nonlinear FEM.

The authors' beam and armadillo (``nnwarp-authors/``, shipped in the package; see
`nnwarp.mesh.shipped`) hang under gravity.
For each model the demo runs NNWarp, plain linear elasticity, and full Neo-Hookean FEM
(for the armadillo only the first frames: a full frame costs seconds there), writes the
NNWarp animation as a VTU series with a PVD index (ParaView), prints and writes an error and
timing table in Markdown, and, when pyvista is installed, a GIF of the NNWarp run and a
side-by-side picture of the settled shapes (static equilibrium under the same load:
full FEM, NNWarp, linear), coloured by the error against full FEM. A missing mesh file is
an error naming the folders searched, never a silent swap for another model.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nnwarp.errors import RenderError
from nnwarp.files import atomic_write_bytes
from nnwarp.mesh.io import anchor_nodes_from_dofs, read_anchor_dofs, read_mesh
from nnwarp.mesh.shipped import mesh_path
from nnwarp.mesh.tetmesh import TetMesh
from nnwarp.nn.mlp import MLP
from nnwarp.nn.nets import load_shipped_net
from nnwarp.sim.full import solve_static
from nnwarp.sim.recording import FrameWriter
from nnwarp.sim.registry import build
from nnwarp.sim.run import AfterStep, run_simulation
from nnwarp.sim.setup import DT, RAYLEIGH, Body, Setup, Stepping
from nnwarp.sim.simulator import BuildOptions
from nnwarp.sim.state import State


def _relative_l2(u: np.ndarray, ref: np.ndarray) -> float:
    return float(np.linalg.norm(u - ref) / max(np.linalg.norm(ref), 1e-300))


@dataclass(frozen=True)
class Scene:
    """One demo model: mesh, anchors, material and how long to run."""

    name: str
    mesh: TetMesh
    anchors: np.ndarray
    young: float
    poisson: float
    frames: int
    reference_frames: int


def demo_scenes(quick: bool) -> list[Scene]:
    """The demo's models: the authors' beam, and (unless ``quick``) their armadillo.

    Raises
    ------
    MeshFileError
        If a mesh or anchor file is in none of the mesh folders (`nnwarp.mesh.shipped`).
    """
    scenes = []
    frames = 40 if quick else 200
    beam = read_mesh(mesh_path("nnwarp-authors/dummybar.1"), name="beam")
    anchors = anchor_nodes_from_dofs(
        read_anchor_dofs(mesh_path("nnwarp-authors/dummybar.1.constraint.txt")), beam.n_nodes
    )
    scenes.append(Scene("beam", beam, anchors, 5e3, 0.3, frames, frames))
    if not quick:
        armadillo = read_mesh(mesh_path("nnwarp-authors/armadillo.1"), name="armadillo")
        anchors = anchor_nodes_from_dofs(
            read_anchor_dofs(mesh_path("nnwarp-authors/armadillo.1.constraint.txt")),
            armadillo.n_nodes,
        )
        # Soft enough that gravity gives a large deformation (max |u| / r = 0.3 settled).
        scenes.append(Scene("armadillo", armadillo, anchors, 300.0, 0.3, 100, 6))
    return scenes


def run_scene(scene: Scene, out: Path, net: MLP, dt: float = DT) -> dict:
    """Simulate one scene with NNWarp, linear and full FEM; write frames; return figures.

    Every method is built from one `Setup` (`nnwarp.sim.registry.build`) and stepped by
    `nnwarp.sim.run.run_simulation`: full FEM first (its first ``reference_frames``
    frames are the reference), then linear, then NNWarp, whose frames are written.
    """
    body = Body(scene.mesh, scene.anchors, young=scene.young, poisson=scene.poisson)
    setup = Setup(body, Stepping(dt=dt))
    t0 = time.perf_counter()
    nnw = build("nnwarp", setup, BuildOptions(net=net, net_dtype="float64"))
    lin = build("linear", setup)
    setup_s = time.perf_counter() - t0
    full = build("full", setup)
    f = setup.forces()
    reference: list[np.ndarray] = []
    linear: list[np.ndarray] = []

    def keep(into: list[np.ndarray]) -> AfterStep:
        return lambda k, before, new, forces: into.append(new.u)

    t_full = run_simulation(full, f, scene.reference_frames, after_step=keep(reference)).seconds
    run_simulation(lin, f, scene.reference_frames, after_step=keep(linear))
    writer = FrameWriter(scene.mesh, out / scene.name, name=scene.name)
    err_nn, err_lin = [], []
    gif_every = max(1, scene.frames // 60)
    gif_frames = []

    def record(k: int, before: State, new: State, forces: np.ndarray) -> None:
        point_data = {"linear_displacement": new.aux["u_linear"]}
        if k < len(reference):
            err_nn.append(_relative_l2(new.u, reference[k]))
            err_lin.append(_relative_l2(linear[k], reference[k]))
            point_data["full_fem_displacement"] = reference[k]
        writer.write(new.time, new.u, **point_data)
        if k % gif_every == 0 or k == scene.frames - 1:
            gif_frames.append(new.u)

    run = run_simulation(nnw, f, scene.frames, after_step=record)
    s_nn, t_nn = run.state, run.seconds
    r = scene.mesh.bounding_sphere[1]
    row = {
        "model": scene.name,
        "tets": scene.mesh.n_tets,
        "frames": scene.frames,
        "reference_frames": scene.reference_frames,
        "max_displacement_over_radius": float(np.linalg.norm(s_nn.u, axis=1).max() / r),
        "error_nnwarp": float(np.mean(err_nn)),
        "error_linear": float(np.mean(err_lin)),
        "error_nnwarp_last": float(err_nn[-1]),
        "error_linear_last": float(err_lin[-1]),
        "nnwarp_ms": 1e3 * float(np.median(t_nn)),
        "full_ms": 1e3 * float(np.median(t_full)),
        "setup_s": setup_s,
        "pvd": str(writer.pvd_path),
    }
    # The settled shape: static equilibrium under the same load, for every model.
    t = time.perf_counter()
    u_ref, _ = solve_static(full.body, f, load_steps=4)
    static_full_s = time.perf_counter() - t
    u_nn, converged = nnw.equilibrium(f)
    u_lin, _ = lin.equilibrium(f)
    row.update(
        static_error_nnwarp=_relative_l2(u_nn, u_ref),
        static_error_linear=_relative_l2(u_lin, u_ref),
        static_max_displacement_over_radius=float(np.linalg.norm(u_ref, axis=1).max() / r),
        static_full_s=static_full_s,
        static_fixed_point_converged=converged,
    )
    row["pictures"] = _pictures(scene, out, gif_frames, u_ref, u_nn, u_lin)
    return row


def _pictures(
    scene: Scene,
    out: Path,
    frames: list[np.ndarray],
    u_full: np.ndarray,
    u_nn: np.ndarray,
    u_lin: np.ndarray,
) -> list[str]:
    """GIF of the NNWarp run and a side-by-side of the static poses (if pyvista is there)."""
    try:
        from nnwarp.render.offscreen import render_gif, render_side_by_side
    except ImportError:  # pragma: no cover - the render extra is not installed
        return []

    written = []
    try:
        gif = render_gif(scene.mesh, frames, out / f"{scene.name}.gif", title=scene.name)
        written.append(str(gif))
        panels = {"full FEM": u_full, "NNWarp": u_nn, "linear": u_lin}
        side = render_side_by_side(
            scene.mesh, panels, out / f"{scene.name}_comparison.png", reference="full FEM"
        )
        written.append(str(side))
    except RenderError as exc:  # no offscreen OpenGL here: keep the rest of the demo
        print(f"[demo] pictures skipped: {exc}")
    return written


def markdown(rows: list[dict]) -> str:
    lines = [
        "| model | tets | frames (FEM ref.) | dynamic error linear mean / last "
        "| dynamic error NNWarp mean / last | static error linear | static error NNWarp "
        "| NNWarp ms/frame | full FEM ms/frame | speed-up |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['model']} | {r['tets']} | {r['frames']} ({r['reference_frames']}) "
            f"| {100 * r['error_linear']:.1f}% / {100 * r['error_linear_last']:.1f}% "
            f"| {100 * r['error_nnwarp']:.1f}% / {100 * r['error_nnwarp_last']:.1f}% "
            f"| {100 * r['static_error_linear']:.1f}% | {100 * r['static_error_nnwarp']:.1f}% "
            f"| {r['nnwarp_ms']:.2f} | {r['full_ms']:.0f} | {r['full_ms'] / r['nnwarp_ms']:.0f}x |"
        )
    return "\n".join(lines) + "\n"


def _write_summary(out: Path, rows: list[dict], stopped: str | None = None) -> str:
    """Write ``out/summary.md`` of the models in ``rows`` (with a line saying the run
    stopped, when ``stopped``) and return its table."""
    table = markdown(rows)
    errors = "Relative L2 error of node displacements against full Neo-Hookean FEM, "
    errors += "shipped Neo-Hookean net, gravity. Dynamic: mean over the full-FEM reference"
    errors += f" frames and at the last one (implicit Euler, dt = {DT:g} s, Rayleigh {RAYLEIGH})."
    errors += " Static: the settled shape (NNWarp's quasi-static fixed point against the"
    errors += " nonlinear equilibrium).\n\n"
    note = f"**The demo was {stopped}.**\n\n" if stopped else ""
    atomic_write_bytes(out / "summary.md", ("# nnwarp demo\n\n" + note + errors + table).encode())
    return table


def run_demo(out: Path, quick: bool = False) -> list[dict]:
    """Run the demo into folder `out` and print a summary."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    net = load_shipped_net("neo-hookean")
    rows = []
    t0 = time.perf_counter()
    scenes = demo_scenes(quick)
    try:
        for scene in scenes:
            print(
                f"[demo] {scene.name}: {scene.mesh.n_tets} tets, {scene.frames} frames ...",
                flush=True,
            )
            rows.append(run_scene(scene, out, net))
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: the summary of the scenes done
        if rows:
            _write_summary(out, rows, f"interrupted after {len(rows)} of {len(scenes)} models")
            print(f"[demo] wrote {out / 'summary.md'} ({len(rows)} of {len(scenes)} models)")
        raise
    table = _write_summary(out, rows)
    print(table)
    for r in rows:
        for picture in r["pictures"]:
            print(f"[demo] wrote {picture}")
    seconds = time.perf_counter() - t0
    print(f"[demo] wrote {out}/ (PVD animations, GIFs, comparisons, summary.md) in {seconds:.0f} s")
    return rows
