"""Ten public surfaces meshed by ``nnwarp mesh tetrahedralize`` at one target size (nine
where the Stanford armadillo, which is not shipped, is absent).

    python benchmarks/meshing.py [--target-tets 20000] [--out OUT] [--json FILE]

Writes the surfaces into OUT/surfaces (derived ones made here), meshes each with the
command line (a subprocess, so the wall time includes start-up), reads every output back
and checks its volumes, and prints a Markdown table: input triangles, output tets and
their ratio to ``--target-tets`` (the mesher aims within about 30 %), seconds, which
mesher ran and why, and a line naming any surface skipped and why. The surfaces:

- bunny (OFF; Stanford, shipped), armadillo (OBJ; Stanford via odedstein/meshes, from
  ``$NNWARP_MESHES/classic``, not shipped: skipped, and said so, when absent);
- the bunny with per-corner normals and texture coordinates (OBJ, 3 ``vn`` a triangle);
- the bunny subdivided twice, a dense 111k-triangle surface (binary PLY);
- the boundaries of the authors' dragon (binary STL) and of polyfem's Armadillo13K (OFF);
- the VegaFEM beam3 boundary (a thin 0.12 x 1 x 0.04 bar, ASCII PLY);
- a torus (OBJ), two overlapping cubes (self-intersecting, OFF), two cubes that share one
  edge (non-manifold, OBJ).
"""

from __future__ import annotations

import interrupt_guard  # noqa: F401 - first: Ctrl-C in the imports below is one line

# isort: split
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from common import Figures, add_json_option, count, parser, run
from nnwarp.mesh.io import read_mesh
from nnwarp.mesh.shipped import find_mesh, mesh_path
from nnwarp.mesh.surface import read_surface


def _boundary(mesh) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001 - a TetMesh
    faces = mesh.boundary_faces
    used = np.unique(faces)
    remap = np.full(mesh.n_nodes, -1)
    remap[used] = np.arange(len(used))
    return mesh.X[used], remap[faces]


def _cube(offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    return np.asarray(box.vertices) + offset, np.asarray(box.faces)


def _obj_with_corner_normals(path: Path, V: np.ndarray, F: np.ndarray) -> None:
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in V]
    lines += [f"vt {0.5 + 0.5 * x:.5f} {0.5 + 0.5 * y:.5f}" for x, y, _ in V[F.ravel()]]
    lines += [f"vn {a:.6f} {b:.6f} {c:.6f}" for a, b, c in np.repeat(n, 3, axis=0)]
    for i, (a, b, c) in enumerate(F + 1):
        t = 3 * i + 1
        lines.append(f"f {a}/{t}/{t} {b}/{t + 1}/{t + 1} {c}/{t + 2}/{t + 2}")
    path.write_text("\n".join(lines) + "\n")


def make_surfaces(folder: Path) -> tuple[list[tuple[str, Path, str]], list[str]]:
    """(name, file, what) of the ten surfaces, written into ``folder``, and a line per
    surface skipped (the armadillo scan where absent)."""
    import trimesh

    folder.mkdir(parents=True, exist_ok=True)
    out = [("bunny", mesh_path("classic/bunny.off"), "Stanford bunny scan")]
    skipped = []
    armadillo = find_mesh("classic/armadillo.obj")
    if armadillo is not None:
        out.append(("armadillo", armadillo, "Stanford armadillo scan"))
    else:
        skipped.append(
            "armadillo (Stanford scan): classic/armadillo.obj is not shipped and not in"
            " $NNWARP_MESHES"
        )
    V, F = read_surface(mesh_path("classic/bunny.off"))
    _obj_with_corner_normals(folder / "bunny_normals.obj", V, F)
    out.append(("bunny, per-corner vn/vt", folder / "bunny_normals.obj", "3 vn a triangle"))
    Vd, Fd = trimesh.remesh.subdivide(V, F)
    Vd, Fd = trimesh.remesh.subdivide(Vd, Fd)
    trimesh.Trimesh(Vd, Fd, process=False).export(folder / "bunny_dense.ply")
    out.append(("bunny, subdivided twice", folder / "bunny_dense.ply", "dense"))
    dragon = _boundary(read_mesh(mesh_path("nnwarp-authors/dragon.1")))
    trimesh.Trimesh(*dragon, process=False).export(folder / "dragon.stl")
    out.append(("dragon (authors')", folder / "dragon.stl", "binary STL"))
    arm13 = _boundary(read_mesh(mesh_path("classic/Armadillo13K.msh")))
    trimesh.Trimesh(*arm13, process=False).export(folder / "armadillo13k.off")
    out.append(("Armadillo13K (polyfem)", folder / "armadillo13k.off", "OFF"))
    beam3 = _boundary(read_mesh(mesh_path("classic/beam3_tet.veg")))
    trimesh.Trimesh(*beam3, process=False).export(folder / "beam3.ply", encoding="ascii")
    out.append(("VegaFEM beam3", folder / "beam3.ply", "thin bar, ASCII PLY"))
    torus = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3)
    torus.export(folder / "torus.obj")
    out.append(("torus", folder / "torus.obj", "genus 1"))
    (Va, Fa), (Vb, Fb) = _cube(np.zeros(3)), _cube(np.full(3, 0.3))
    trimesh.Trimesh(np.r_[Va, Vb], np.r_[Fa, Fb + len(Va)], process=False).export(
        folder / "overlapping_cubes.off"
    )
    out.append(("two overlapping cubes", folder / "overlapping_cubes.off", "self-intersecting"))
    (Va, Fa), (Vb, Fb) = _cube(np.zeros(3)), _cube(np.array([1.0, 1.0, 0.0]))
    trimesh.Trimesh(np.r_[Va, Vb], np.r_[Fa, Fb + len(Va)], process=False).export(
        folder / "edge_cubes.obj"
    )
    out.append(("two cubes sharing an edge", folder / "edge_cubes.obj", "non-manifold edge"))
    return out, skipped


def _short(reason: str) -> str:
    """TetGen's refusal in a few words (the command prints it whole)."""
    if "not edge-manifold" in reason:
        return "an edge in more than two triangles"
    if "not closed" in reason:
        return "a hole"
    return reason.removeprefix("TetGen failed: ").split(";")[0].strip().rstrip(".")


def mesh_one(surface: Path, out: Path, target: int) -> dict:
    """Run the command line on one surface; return its figures."""
    cmd = [sys.executable, "-m", "nnwarp", "mesh", "tetrahedralize", str(surface), str(out)]
    cmd += ["--target-tets", str(target), "--quiet"]
    t0 = time.perf_counter()
    # In a session of its own, the child gets no Ctrl-C from the terminal nor SIGTERM
    # sent to this process group: this process alone reports an interruption, and
    # subprocess.run kills the child on the way out.
    done = subprocess.run(
        cmd, capture_output=True, text=True, env=dict(os.environ), start_new_session=True
    )
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        return {"ok": False, "error": done.stderr.strip()[-300:], "wall_s": wall}
    said = (done.stdout.strip().splitlines() or [""])[-1]
    m = re.search(
        r"\((\d+) nodes, (\d+) tets; mesher (\w+), ([\d.]+) s(?:; TetGen not used: (.*))?\)", said
    )
    if m is None:  # the command's summary line is not as expected: a failed row, not a crash
        return {"ok": False, "error": f"no summary line in its output: {said!r}", "wall_s": wall}
    mesh = read_mesh(out)
    return {
        "ok": True,
        "nodes": int(m.group(1)),
        "tets": int(m.group(2)),
        "mesher": m.group(3),
        "mesh_s": float(m.group(4)),
        "wall_s": wall,
        "why": _short(m.group(5) or ""),
        "min_volume": float(mesh.volumes.min()),
        "all_positive": bool((mesh.volumes > 0).all()),
    }


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument(
        "--target-tets", type=count(1), default=20000, help="tets wanted of each surface"
    )
    ap.add_argument(
        "--out", default="benchmarks/out/meshing", help="folder of the surfaces and meshes"
    )
    add_json_option(ap)
    args = ap.parse_args()
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        ap.error(f"--out: {out} is a file, not a folder")
    skipped: list[str] = []
    report = Figures(
        "meshing",
        args.json,
        target_tets=args.target_tets,
        rows=[],
        skipped=skipped,
        done=lambda: bool(report.rows),  # a surface meshed, not only the skipped list
    )
    rows = report.rows
    surfaces, skipped[:] = make_surfaces(out / "surfaces")
    for line in skipped:
        print(f"skipped {line}", file=sys.stderr, flush=True)
    for name, path, what in surfaces:
        V, F = read_surface(path)
        row = {"surface": name, "file": path.name, "what": what, "input_faces": len(F)}
        row.update(mesh_one(path, out / f"{Path(path).stem}.vtu", args.target_tets))
        if row["ok"]:
            row["tets_over_target"] = row["tets"] / args.target_tets
        rows.append(row)
        print(f"{name}: {row}", file=sys.stderr, flush=True)
    print(f"\nTarget {args.target_tets} tets; {report.machine}\n")
    print(
        "| surface | file | input triangles | output tets | tets / target"
        " | seconds (meshing / wall) | mesher | note |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        if not r["ok"]:
            print(
                f"| {r['surface']} | {r['file']} | {r['input_faces']} | failed | | | |"
                f" {r['error']} |"
            )
            continue
        note = r["what"] + (f"; TetGen not used: {r['why']}" if r["why"] else "")
        print(
            f"| {r['surface']} | {r['file']} | {r['input_faces']:,} | {r['tets']:,} |"
            f" {r['tets_over_target']:.2f} | {r['mesh_s']:.1f} / {r['wall_s']:.1f} |"
            f" {r['mesher']} | {note} |"
        )
    for line in skipped:
        print(f"\nSkipped: {line}.")
    report.write()
    if not all(r["ok"] and r["all_positive"] for r in rows):
        sys.exit(1)


if __name__ == "__main__":
    run(main)
