"""`nnwarp compare` and `nnwarp bench`: every method runs, tables and files come out."""

from __future__ import annotations

import json
import warnings
from dataclasses import replace

import numpy as np
import pytest

from nnwarp.cli import main
from nnwarp.errors import ConvergenceError, ParameterError
from nnwarp.evaluate.bench import MODELS, PAPER
from nnwarp.evaluate.bench import markdown_table as bench_table
from nnwarp.evaluate.compare import (
    METHODS,
    CompareConfig,
    markdown_table,
    parse_methods,
    run_comparison,
)
from nnwarp.mesh.load import load_mesh


@pytest.fixture(scope="module")
def tiny():
    mesh, anchors = load_mesh("beam", resolution=(8, 2, 2))
    config = CompareConfig(frames=3, young=2e3, dt=0.05)
    return mesh, anchors, run_comparison(mesh, anchors, METHODS, config)


def test_every_method_runs_and_is_measured(tiny):
    mesh, anchors, result = tiny
    assert list(result["methods"]) == list(METHODS)
    assert mesh.X[anchors, 0].min() > 2.9  # anchored at the +x end, like the training beam
    for name, row in result["methods"].items():
        assert len(row["errors"]) == 3
        assert np.isfinite(row["mean_error"]) and row["ms_per_frame"] > 0, name
        assert result["final"][name].shape == mesh.X.shape
    assert result["methods"]["full"]["mean_error"] == 0.0
    assert result["methods"]["linear"]["max_displacement"] > 0.01
    s = result["summary"]
    assert s["best_baseline"] in ("modal", "rotation-strain")
    table = markdown_table(result)
    assert "| NNWarp |" in table and "co-rotational" in table


def test_parse_methods():
    assert parse_methods("rsw, MW,corot,linear") == [
        "rotation-strain",
        "modal",
        "corotational",
        "linear",
    ]
    with pytest.raises(ParameterError, match="unknown method"):
        parse_methods("linear,magic")


@pytest.mark.parametrize(
    ("config", "methods", "match"),
    [
        # TypeErrors inside the run: "'float' object cannot be interpreted as an integer"
        (CompareConfig(frames=2.5), ["linear"], r"frames must be an integer >= 1, got 2.5"),
        (CompareConfig(frames="10"), ["linear"], r"frames must be an integer >= 1, got '10'"),
        (CompareConfig(frames=True), ["linear"], r"frames must be an integer >= 1, got True"),
        (
            CompareConfig(static=True, timing_frames=1.5),
            ["linear"],
            r"timing_frames must be an integer >= 1, got 1.5",
        ),
        (CompareConfig(fixed_dofs=(0.5,)), ["linear"], r"fixed_dofs must be a 1-D array of DOF"),
        ({"frames": 2}, ["linear"], r"config must be a CompareConfig, got dict"),
        # "force_scale must be finite and >= 0, got inf" (full FEM's Newton)
        (CompareConfig(density=1e300), ["linear"], r"density must be at most 1e\+30 kg/m\^3"),
        (CompareConfig(gravity=(0, -1e300, 0)), ["linear"], r"gravity g must be at most 1e\+30"),
        (CompareConfig(gravity=(0, -9.81)), ["linear"], r"gravity g must be a 3-vector"),
    ],
)
def test_a_bad_config_is_named_before_any_row_runs(config, methods, match) -> None:
    """fixed_dofs (0.5,) was truncated to DOF 0; the rest failed inside the run."""
    mesh, anchors = load_mesh("beam", resolution=(4, 1, 1))
    with pytest.raises(ParameterError, match=match):
        run_comparison(mesh, anchors, methods, config)


def test_methods_may_be_one_string():
    """A string "linear" was read as the methods l, i, n, e, a, r."""
    mesh, anchors = load_mesh("beam", resolution=(4, 1, 1))
    result = run_comparison(mesh, anchors, "linear", CompareConfig(frames=1))
    assert sorted(result["methods"]) == ["full", "linear"]


def test_beam_shapes_are_anchored_at_plus_x():
    for kind in ("tapered", "bent"):
        mesh, anchors = load_mesh(kind, resolution=(6, 2, 2))
        assert np.allclose(mesh.X[anchors, 0], mesh.X[:, 0].max())


def test_compare_cli_writes_table_chart_renders_json(tmp_path, capsys):
    out, js = tmp_path / "cmp", tmp_path / "cmp.json"
    rc = main(
        [
            "compare",
            "tapered",
            "--resolution",
            "6,2,2",
            "--methods",
            "linear,modal,nnwarp",
            "--frames",
            "2",
            "--direction",
            "0,0,1",
            "--magnitude",
            "2",
            "--out",
            str(out),
            "--json",
            str(js),
            "--quiet",
        ]
    )
    assert rc == 0
    assert "| modal warping |" in capsys.readouterr().out
    for name in ("compare.md", "errors.png", "frames.png"):
        assert (out / name).stat().st_size > 0
    data = json.loads(js.read_text())
    assert set(data["methods"]) == {"linear", "modal", "nnwarp", "full"}
    assert data["config"]["direction"] == [0.0, 0.0, 1.0]


def test_compare_cli_reports_bad_arguments(capsys):
    assert main(["compare", "beam", "--methods", "nope", "--frames", "1"]) == 2
    assert "unknown method" in capsys.readouterr().err


def test_bench_table_formats_the_paper_figures():
    row = {
        "model": "beam",
        "tets": 2629,
        "factorization_ms": 6.9,
        "solve_ms": 0.5,
        "correction_ms": 3.0,
        "frame_ms": 2.0,
        "fps": 500.0,
        "paper": PAPER["beam"],
        "ratio": {"factorization": 1.0, "solve": 0.5, "correction": 2.0, "fps": 1.5},
    }
    table = bench_table([row])
    assert "| beam | 2629 (2629) | 6.9 (6.9, x1.00) |" in table
    assert "500 (333, x1.50) | - | - |" in table
    assert set(MODELS) <= set(PAPER)
    dragon = {
        **row,
        "model": "dragon",
        "tets": 51850,
        "paper": PAPER["dragon"],
        "substructured": {"domains": 14, "workers": 2, "frame_ms": 12.5, "fps": 80.0},
        "ratio": {**row["ratio"], "fps_substructured": 5.0},
    }
    assert "| 14 (14), 2, 12.50 | 80 (16, x5.00) |" in bench_table([dragon])


def test_bench_cli_on_the_authors_beam(tmp_path, capsys):
    js = tmp_path / "bench.json"
    assert main(["bench", "--models", "beam", "--frames", "2", "--json", str(js), "--quiet"]) == 0
    assert "| beam | 2629" in capsys.readouterr().out
    row = json.loads(js.read_text())["rows"][0]
    assert row["tets"] == PAPER["beam"]["tets"] and row["fps"] > 0


def test_tangent_damping_reaches_full_and_corotational_fem():
    """`damping="tangent"` changes the reference and the co-rotational baseline (the
    rotation-invariant damping lets the beam sag further in the same time) and nothing
    else: linear and NNWarp take the same steps."""
    mesh, anchors = load_mesh("beam", resolution=(8, 2, 2))
    runs = {
        d: run_comparison(
            mesh,
            anchors,
            ["linear", "corotational", "nnwarp"],
            CompareConfig(frames=8, young=1e3, dt=0.05, rayleigh=(0.5, 0.2), damping=d),
        )
        for d in ("rest", "tangent")
    }
    rest, tangent = (runs[d]["final"] for d in ("rest", "tangent"))
    for name in ("linear", "nnwarp"):
        np.testing.assert_allclose(tangent[name], rest[name], atol=1e-12)
    for name in ("full", "corotational"):
        assert tangent[name][:, 1].min() < rest[name][:, 1].min() - 1e-3, name
    # Each co-rotational run tracks the full FEM run that damps the same way.
    for d in ("rest", "tangent"):
        assert runs[d]["methods"]["corotational"]["final_error"] < 0.05
    assert runs["tangent"]["config"]["damping"] == "tangent"
    with pytest.raises(ParameterError, match="unknown damping"):
        run_comparison(mesh, anchors, ["linear"], CompareConfig(frames=1, damping="k0"))


def test_static_comparison_ranks_the_equilibria():
    """`static=True`: every method's equilibrium under the load, against full FEM's. At a
    load bending the beam far (max |u| about 1.3 r), linear is worst, the warps in between,
    and co-rotational FEM close (Neo-Hookean at small strain); NNWarp's fixed point
    converges, well below the warps. The table and JSON say it is static."""
    mesh, anchors = load_mesh("beam", resolution=(12, 2, 2))
    config = CompareConfig(young=2e3, static=True, timing_frames=3)
    result = run_comparison(mesh, anchors, METHODS, config)
    rows = result["methods"]
    assert rows["full"]["mean_error"] == 0.0 and rows["full"]["max_displacement"] > 3.0
    assert rows["linear"]["mean_error"] > rows["rotation-strain"]["mean_error"] > 0.1
    assert rows["corotational"]["mean_error"] < 0.03
    assert rows["nnwarp"]["converged"]
    # The net is what the warps lack at large bending: measured 7.9% against 23.0%.
    assert rows["nnwarp"]["mean_error"] < 0.5 * rows["rotation-strain"]["mean_error"]
    assert all(r["ms_per_frame"] > 0 for r in rows.values())
    assert result["summary"]["time_ratio"] > 0
    assert result["summary"]["error_ratio"] == pytest.approx(
        rows["nnwarp"]["mean_error"]
        / min(rows[m]["mean_error"] for m in ("modal", "rotation-strain"))
    )
    table = markdown_table(result)
    assert "static equilibrium" in table and "| NNWarp |" in table
    # bending does not buckle the beam: the check says so, with its load factor
    assert not result["stability"]["buckles"] and result["stability"]["load_factor"] > 1.0
    assert "Buckling check: the linear branch is stable" in table


def test_static_comparison_warns_where_the_load_buckles_the_body():
    """The beam anchored at its +x end and pushed along +x by its own weight: at E = 2e3
    the linear branch's critical load factor is 1.003, at E = 1e3 half that, so the load
    is twice the first buckling load and a warning says full FEM is on another branch.
    Pulled along -x (tension) nothing buckles."""
    mesh, anchors = load_mesh("beam", resolution=(12, 2, 2))
    assert np.all(mesh.X[anchors, 0] > 2.9)
    for young, g, lam in ((2e3, 9.8, 1.003), (1e3, 9.8, 0.501), (1e3, -9.8, None)):
        config = CompareConfig(young=young, static=True, timing_frames=1, gravity=(g, 0.0, 0.0))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = run_comparison(mesh, anchors, ["linear"], config)
        stability = result["stability"]
        buckled = [w for w in caught if "another branch" in str(w.message)]
        if lam is None:
            assert stability["load_factor"] is None and not stability["buckles"]
        else:
            assert stability["load_factor"] == pytest.approx(lam, rel=0.01)
        assert stability["buckles"] == (lam is not None and lam < 1.0) == bool(buckled)
        if buckled:
            assert "the load is 1.99 x the first buckling load" in str(buckled[0].message)
            assert "Buckling check: buckles" in markdown_table(result)


def test_compare_cli_static(tmp_path, capsys):
    out = tmp_path / "static.json"
    code = main(
        [
            "compare",
            "beam",
            "--resolution",
            "8,2,2",
            "--static",
            "--timing-frames",
            "2",
            "--young",
            "3e3",
            "--methods",
            "linear,nnwarp",
            "--json",
            str(out),
            "--quiet",
        ]
    )
    assert code in (0, None)
    assert "static equilibrium" in capsys.readouterr().out
    data = json.loads(out.read_text())
    assert data["config"]["static"] is True and data["config"]["timing_frames"] == 2
    assert set(data["methods"]) == {"linear", "nnwarp", "full"}


def test_net_precision_changes_nnwarp_by_round_off_only():
    mesh, anchors = load_mesh("beam", resolution=(8, 2, 2))
    finals = [
        run_comparison(
            mesh, anchors, ["nnwarp"], CompareConfig(frames=5, young=2e3, dt=0.05, net_dtype=d)
        )["final"]["nnwarp"]
        for d in ("float32", "float64")
    ]
    scale = np.abs(finals[1]).max()
    assert scale > 0.05
    np.testing.assert_allclose(finals[0], finals[1], atol=1e-5 * scale)
    with pytest.raises(ParameterError, match="net_dtype"):
        run_comparison(mesh, anchors, ["nnwarp"], CompareConfig(frames=1, net_dtype="half"))


def test_refined_rows_and_the_physics_check():
    """`refine=K`: NNWarp's static row is refined toward full FEM and its residual falls;
    every row carries the physics check (full FEM's residual ~ 0, linear's large); the
    force-rotated row is NNWarp with a zero net; a refined dynamic run tracks full FEM's
    steps more closely than the plain one."""
    mesh, anchors = load_mesh("beam", resolution=(12, 2, 2))
    methods = ["linear", "rotated", "nnwarp"]
    plain = run_comparison(
        mesh, anchors, methods, CompareConfig(young=2e3, static=True, timing_frames=1)
    )
    refined = run_comparison(
        mesh, anchors, methods, CompareConfig(young=2e3, static=True, timing_frames=1, refine=20)
    )
    p, r = plain["methods"], refined["methods"]
    assert p["full"]["residual"] < 1e-6 and p["linear"]["residual"] > 1.0
    assert r["nnwarp"]["mean_error"] < 0.25 * p["nnwarp"]["mean_error"]
    assert r["nnwarp"]["residual"] < 0.1 * p["nnwarp"]["residual"]
    assert r["nnwarp"]["refine"]["start"] in ("nnwarp", "rotated", "linear")
    assert p["rotated"]["mean_error"] != p["nnwarp"]["mean_error"]
    assert "NNWarp refined (20 it.)" in markdown_table(refined)
    dyn = [
        run_comparison(
            mesh, anchors, ["nnwarp"], CompareConfig(frames=10, young=2e3, dt=0.05, refine=k)
        )
        for k in (0, 3)
    ]
    assert (
        dyn[1]["methods"]["nnwarp"]["mean_error"] < 0.5 * dyn[0]["methods"]["nnwarp"]["mean_error"]
    )
    assert dyn[1]["methods"]["nnwarp"]["residual"] < dyn[0]["methods"]["nnwarp"]["residual"]


def test_substructured_row_settles_on_the_domains_file(tmp_path) -> None:
    """`CompareConfig(domains=FILE)` adds NNWarp substructured on those domains; its
    static pose is settled by its own damped dynamics, and it is measured like the rest."""
    from nnwarp.mesh.generate import beam_shape_domains
    from nnwarp.mesh.io import write_domains
    from nnwarp.mesh.load import beam_like

    resolution = (12, 2, 2)
    mesh, anchors = beam_like("T", resolution)
    path = tmp_path / "T.domains.txt"
    write_domains(path, beam_shape_domains("T", resolution))
    config = CompareConfig(young=2e3, static=True, timing_frames=2, domains=str(path))
    result = run_comparison(mesh, anchors, ["linear", "nnwarp"], config)
    rows = result["methods"]
    assert list(rows) == ["linear", "nnwarp", "full", "substructured"]
    sub = rows["substructured"]
    assert sub["converged"] and sub["inverted"] == 0
    # substructured NNWarp on the T's three domains: far closer to full FEM than linear
    assert 0 < sub["mean_error"] < 0.5 * rows["linear"]["mean_error"]
    assert "| NNWarp substructured |" in markdown_table(result)
    with pytest.raises(ParameterError, match="needs domains"):
        run_comparison(mesh, anchors, ["substructured"], CompareConfig(static=True))


@pytest.mark.parametrize(
    "stop", [ConvergenceError("Newton failed", [1.0]), KeyboardInterrupt()], ids=["error", "ctrl-c"]
)
def test_a_method_stopped_midway_stops_its_worker_process(tmp_path, monkeypatch, stop) -> None:
    """The substructured row's simulator is closed, its worker process (workers = 2)
    stopped, when its run fails or is interrupted, while the error is still held (a
    traceback keeps the simulator alive: the worker ran on until it was collected)."""
    import nnwarp.evaluate.compare as compare
    from nnwarp.mesh.generate import beam_shape_domains
    from nnwarp.mesh.io import write_domains
    from nnwarp.mesh.load import beam_like
    from nnwarp.substructure.simulate import SubstructuredSimulator

    resolution = (6, 2, 2)
    mesh, anchors = beam_like("T", resolution)
    path = tmp_path / "T.domains.txt"
    write_domains(path, beam_shape_domains("T", resolution))
    built, real = [], compare.simulate

    def simulate(sim, forces, frames, check=None):  # noqa: ANN001, ANN202
        if isinstance(sim, SubstructuredSimulator):
            built.append(sim)
            sim.step(sim.init_state(), forces)  # the worker is up and stepping
            raise stop
        return real(sim, forces, frames, check)

    monkeypatch.setattr(compare, "simulate", simulate)
    config = CompareConfig(frames=2, young=2e3, domains=str(path), workers=2)
    with pytest.raises(type(stop)) as held:  # (held: its traceback, and the simulator)
        run_comparison(mesh, anchors, ["linear"], config)
    (sim,) = built
    worker = sim.inner.worker
    assert worker.closed and worker._process.poll() is not None, "the worker still runs"
    del held


def test_static_comparison_reports_full_fems_newton_steps() -> None:
    """`nnwarp compare --static` is not silent during full FEM's Newton solve."""
    mesh, anchors = load_mesh("beam", resolution=(8, 2, 2))
    lines: list[str] = []
    config = CompareConfig(young=2e3, static=True, timing_frames=1)
    run_comparison(mesh, anchors, ["linear"], config, progress=lines.append)
    assert any(line.startswith("load step to") for line in lines), lines
    assert any(line.strip().startswith("Newton 1: residual") for line in lines), lines
    assert any("converged in" in line for line in lines), lines
    assert lines[-1].startswith("linear: static error")  # then each row's line, as before


def test_static_compare_chooses_nnwarp_off_the_beam(tmp_path, capsys):
    """`nnwarp compare MESH --static` on a mesh that is not a beam: the nnwarp row is the
    choice of `nnwarp.evaluate.choice` (smallest error estimate), and says so; on the
    beam, and with a net named, it is the shipped net's as before."""
    from nnwarp.evaluate.compare import default_net
    from nnwarp.mesh.io import write_mesh

    assert default_net("beam", True) == "shipped" and default_net("T", True) == "shipped"
    assert default_net("meshes/nnwarp-authors/dummybar.1", True) == "shipped"
    assert default_net("dragon.1", True) == "auto" and default_net("dragon.1", False) == "shipped"
    mesh, _ = load_mesh("T", resolution=(8, 2, 2))
    path = tmp_path / "tee.vtu"
    write_mesh(mesh, path)
    out = tmp_path / "auto.json"
    args = ["compare", str(path), "--anchors", "x > 2.99", "--static", "--timing-frames", "1"]
    args += ["--young", "3e3"]
    main([*args, "--methods", "linear,nnwarp", "--json", str(out), "--quiet"])
    row = json.loads(out.read_text())["methods"]["nnwarp"]
    choice = row["choice"]
    assert set(choice["candidates"]) == {"nnwarp", "family"}
    estimates = {k: c["estimate"] for k, c in choice["candidates"].items()}
    assert choice["chosen"] == min(estimates, key=estimates.get)
    assert f"chose {choice['chosen']}" in choice["reason"]
    assert "NNWarp (auto: " in capsys.readouterr().out
    main([*args, "--methods", "nnwarp", "--net", "shipped", "--json", str(out), "--quiet"])
    plain = json.loads(out.read_text())["methods"]["nnwarp"]
    assert "choice" not in plain
    if choice["chosen"] == "nnwarp":  # the chosen pose is the candidate's own
        assert plain["mean_error"] == pytest.approx(row["mean_error"], rel=1e-9)


def test_the_domains_beside_a_mesh_are_found_by_their_tet_count(tmp_path):
    from nnwarp.evaluate.compare import beside_domains
    from nnwarp.mesh.io import write_domains, write_mesh

    mesh, _ = load_mesh("T", resolution=(4, 2, 2))
    write_mesh(mesh, tmp_path / "tee.1.node")
    assert beside_domains(str(tmp_path / "tee.1"), mesh.n_tets) is None  # none there
    write_domains(tmp_path / "other4.domains.txt", np.zeros(mesh.n_tets + 1, dtype=int))
    write_domains(tmp_path / "tee4.domains.txt", np.zeros(mesh.n_tets, dtype=int))
    found = beside_domains(str(tmp_path / "tee.1"), mesh.n_tets)
    assert found == str(tmp_path / "tee4.domains.txt")  # the other is for another mesh
    write_domains(tmp_path / "tee5.domains.txt", np.zeros(mesh.n_tets, dtype=int))
    assert beside_domains(str(tmp_path / "tee.1"), mesh.n_tets) is None  # ambiguous
    assert beside_domains("beam", mesh.n_tets) is None


def test_a_chosen_substructured_pose_on_domains_found_beside_the_mesh(tmp_path, monkeypatch):
    """The nnwarp row runs substructured NNWarp when that is chosen, also on the domains
    found beside the mesh (no substructured row of its own then)."""
    from dataclasses import replace

    from nnwarp.evaluate import compare
    from nnwarp.mesh.generate import beam_shape_domains
    from nnwarp.mesh.io import write_domains

    real = compare.choose_static

    def prefer_substructured(*args, **kwargs):
        choice = real(*args, **kwargs)
        choice.name, choice.u = "substructured", choice.candidates["substructured"].u
        return choice

    monkeypatch.setattr(compare, "choose_static", prefer_substructured)
    mesh, anchors = load_mesh("T", resolution=(8, 2, 2))
    path = tmp_path / "tee4.domains.txt"
    write_domains(path, beam_shape_domains("T", (8, 2, 2)))
    config = CompareConfig(young=2e4, static=True, timing_frames=1, choice_domains=str(path))
    result = run_comparison(mesh, anchors, ["linear", "nnwarp"], config, "auto")
    row = result["methods"]["nnwarp"]
    assert set(result["methods"]) == {"linear", "nnwarp", "full"}
    assert row["choice"]["chosen"] == "substructured"
    assert set(row["choice"]["candidates"]) == {"nnwarp", "family", "substructured"}
    assert row["mean_error"] < result["methods"]["linear"]["mean_error"]
    assert "NNWarp (auto: substructured)" in markdown_table(result)
    # refined: from the lowest-energy of the candidates' and the linear pose
    refined = run_comparison(mesh, anchors, ["nnwarp"], replace(config, refine=10), "auto")[
        "methods"
    ]["nnwarp"]
    assert refined["refine"]["start"] in {"nnwarp", "family", "substructured", "linear"}
    assert refined["mean_error"] < 0.5 * row["mean_error"]


@pytest.mark.parametrize("static", [False, True])
def test_full_fems_reference_is_kept_and_reused(tmp_path, monkeypatch, static):
    """With ``reference_folder`` (``nnwarp compare --out``) full FEM's reference is kept,
    and a second comparison with the same key takes it instead of solving: the other
    rows' errors are the same, and full FEM is not built. Another Young's modulus is
    another key; a file that cannot be read is solved again, with a warning."""
    import nnwarp.evaluate.compare as compare

    mesh, anchors = load_mesh("beam", resolution=(8, 2, 2))
    config = CompareConfig(frames=3, young=2e3, dt=0.05, static=static, timing_frames=2)
    first = run_comparison(mesh, anchors, ["linear"], config, reference_folder=tmp_path)
    (kept,) = tmp_path.glob("full-*.npz")
    built = []
    real = compare.build_simulator
    monkeypatch.setattr(
        compare, "build_simulator", lambda m, *a, **k: built.append(m) or real(m, *a, **k)
    )
    again = run_comparison(mesh, anchors, ["linear"], config, reference_folder=tmp_path)
    assert built == ["linear"]  # full FEM came from the file
    assert again["methods"]["full"]["reused"] == str(kept)
    assert again["methods"]["linear"]["mean_error"] == first["methods"]["linear"]["mean_error"]
    assert np.array_equal(again["final"]["full"], first["final"]["full"])
    stiffer = run_comparison(
        mesh, anchors, ["linear"], replace(config, young=3e3), reference_folder=tmp_path
    )
    assert "reused" not in stiffer["methods"]["full"] and len(list(tmp_path.glob("*.npz"))) == 2
    kept.write_bytes(b"not a zip")
    with pytest.warns(UserWarning, match="not a kept reference"):
        solved = run_comparison(mesh, anchors, ["linear"], config, reference_folder=tmp_path)
    assert "reused" not in solved["methods"]["full"]
    assert np.array_equal(solved["final"]["full"], first["final"]["full"])


def test_a_damaged_kept_reference_is_solved_again_not_a_traceback(tmp_path):
    """A kept reference cut short or with a flipped byte (a full disk, a bad copy) is
    refused with the documented warning, whatever zipfile or zlib raises (BadZipFile,
    zlib.error, EOFError: only OSError and ValueError were caught), and never read as
    another reference."""
    from nnwarp.evaluate.reference_store import ReferenceStore

    rng = np.random.default_rng(5)
    nodes, tets = rng.random((30, 3)), rng.integers(0, 30, (20, 4))
    store = ReferenceStore(tmp_path, nodes, tets, np.arange(3), nodes, {"young": 1.0})
    poses = rng.standard_normal((4, 30, 3))
    store.save({"mean_error": 0.0}, poses)
    whole = store.path.read_bytes()
    row, kept = store.load()
    assert row == {"mean_error": 0.0} and np.array_equal(kept, poses)
    damaged = [whole[:n] for n in range(0, len(whole), 97)]
    for at in range(40, len(whole), 53):
        flipped = bytearray(whole)
        flipped[at] ^= 0xFF
        damaged.append(bytes(flipped))
    for data in damaged:
        store.path.write_bytes(data)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            got = store.load()
        if got is None:
            assert [str(w.message) for w in caught if "solving again" in str(w.message)]
        else:  # a byte the archive does not check (a header's unused field): same data
            assert got[0] == row and np.array_equal(got[1], poses)


def test_a_substructured_row_under_newmark_is_refused_before_any_row_runs(monkeypatch):
    """The substructured row steps with implicit Euler only, and said so after the linear
    and full FEM rows had run (minutes of reference on the dragon); the refusal now comes
    first. A static comparison settles with its own stepping and is not refused."""
    import nnwarp.evaluate.compare as compare

    mesh, anchors = load_mesh("beam", resolution=(8, 2, 2))
    built = []
    monkeypatch.setattr(compare, "build_simulator", lambda *a, **k: built.append(a) or 1 / 0)
    config = CompareConfig(frames=2, young=2e3, integrator="newmark", domains="auto")
    with pytest.raises(ParameterError, match="implicit Euler only, got 'newmark'"):
        run_comparison(mesh, anchors, ["linear"], config)
    assert built == []
