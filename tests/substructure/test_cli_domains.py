"""`nnwarp mesh domains`: generated shapes, the authors' files, --auto and --out."""

from importlib.util import find_spec

import numpy as np
import pytest

from conftest import AUTHORS
from nnwarp.cli import main
from nnwarp.mesh.generate import beam_shape, beam_shape_domains
from nnwarp.mesh.io import read_domains, write_domains, write_mesh


def test_generated_t_table_and_out(tmp_path, capsys) -> None:
    out = tmp_path / "t.domains.txt"
    assert main(["mesh", "domains", "T", "--resolution", "6,1,1", "--out", str(out)]) == 0
    text = capsys.readouterr().out.splitlines()
    assert text[0].split() == ["domain", "tets", "nodes", "parent", "depth", "interface", "nodes"]
    # Cells of 1: stem 6 cells, each arm 2; an arm meets the stem over one cell face.
    assert [r.split() for r in text[1:4]] == [
        ["0", "36", "28", "-", "0", "-"],
        ["1", "12", "12", "0", "1", "4"],
        ["2", "12", "12", "0", "1", "4"],
    ]
    assert text[4] == "edges (shared triangles): 0-1 (2), 0-2 (2)"
    assert text[5] == "cycles: none"
    assert text[6].startswith("root 0, 4 anchor nodes, 3 domains, 0 stray tets moved")
    labels = read_domains(out, 60)
    assert np.array_equal(labels, beam_shape_domains("T", (6, 1, 1)))


def test_dragon_file_shows_hierarchy(capsys) -> None:
    args = ["mesh", "domains", str(AUTHORS / "dragon.1")]
    args += ["--anchors", str(AUTHORS / "dragon3.1.constraint.txt")]
    with pytest.warns(UserWarning, match="12 stray"):
        assert main([*args, "--domains", str(AUTHORS / "dragon4.domains.txt")]) == 0
    text = capsys.readouterr().out.splitlines()
    assert len(text) == 1 + 14 + 3
    assert text[10].split() == ["9", "95", "41", "8", "5", "14"]
    assert "7-8 (88)" in text[15] and "8-10" not in text[15]
    assert text[16] == "cycles: none"


def test_file_mesh_needs_a_domain_source(tmp_path, capsys) -> None:
    path = tmp_path / "l.vtu"
    write_mesh(beam_shape("L", resolution=(6, 1, 1)), path)
    assert main(["mesh", "domains", str(path)]) == 2
    err = capsys.readouterr().err
    assert "l.vtu: give a domains file (--domains FILE) or --auto" in err
    # With a file and no anchors the body is free-floating: the root is at the mass centre.
    write_domains(tmp_path / "l.txt", beam_shape_domains("L", (6, 1, 1)))
    assert main(["mesh", "domains", str(path), "--domains", str(tmp_path / "l.txt")]) == 0
    assert "root 0, 0 anchor nodes (free-floating), 2 domains" in capsys.readouterr().out
    bad = ["mesh", "domains", str(path), "--domains", str(tmp_path / "l.txt"), "--auto"]
    with pytest.raises(SystemExit):
        main(bad)
    assert "not allowed with argument" in capsys.readouterr().err


@pytest.mark.skipif(find_spec("coacd") is None, reason="the 'domains' extra")
def test_auto_arrow(capsys) -> None:
    assert main(["mesh", "domains", "arrow", "--auto", "--resolution", "12,2,2"]) == 0
    text = capsys.readouterr().out.splitlines()
    assert text[4] == "edges (shared triangles): 0-1 (8), 0-2 (8)"
    assert [r.split()[1] for r in text[1:4]] == ["288", "96", "96"]


def test_shipped_names_and_a_tetgen_files_anchor_file(tmp_path, capsys, monkeypatch) -> None:
    """A shipped mesh and its domains file by name (it was "file not found"), and the
    anchor file of a TetGen pair named by its .node file (bar.1.constraint.txt, looked
    for as bar.1.node.constraint.txt: the body was taken as free-floating)."""
    monkeypatch.chdir(tmp_path)
    args = ["mesh", "domains", "nnwarp-authors/dragon.1", "--anchors"]
    args += ["nnwarp-authors/dragon3.1.constraint.txt"]
    with pytest.warns(UserWarning, match="12 stray"):
        assert main([*args, "--domains", "nnwarp-authors/dragon4.domains.txt"]) == 0
    assert "14 domains" in capsys.readouterr().out.splitlines()[-1]
    mesh = beam_shape("box", resolution=(6, 1, 1))
    write_mesh(mesh, tmp_path / "bar.1.node")
    anchored = np.flatnonzero(mesh.X[:, 0] < mesh.X[:, 0].min() + 1e-9)
    dofs = [3 * n + c for n in anchored for c in range(3)]
    (tmp_path / "bar.1.constraint.txt").write_text(f"{len(dofs)}\n" + "\n".join(map(str, dofs)))
    write_domains(tmp_path / "one.txt", np.zeros(mesh.n_tets, dtype=np.int64), 1)
    assert main(["mesh", "domains", "bar.1.node", "--domains", "one.txt"]) == 0
    last = capsys.readouterr().out.splitlines()[-1]
    assert last.startswith(f"root 0, {anchored.size} anchor nodes, 1 domains"), last
