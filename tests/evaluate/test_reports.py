"""What the measurement commands measure and say (found by a defect hunt): each net
against its own material, the net named in the reports, a substructured row of one net,
options that would be ignored refused, and failures before the long work."""

from __future__ import annotations

import json

from conftest import MESHES
from nnwarp.cli import main
from nnwarp.fem.materials import canonical_material


def test_a_material_has_one_name():
    assert canonical_material("corot") == "corotational"
    assert canonical_material(" NeoHookean ") == "neo-hookean"
    assert canonical_material("stable-neohookean") == "stable-neo-hookean"
    assert canonical_material("rubber") == "rubber"  # its reader names it


def test_the_suite_checks_a_net_against_its_own_material(monkeypatch):
    """evaluate --generalization judged a StVK net against Neo-Hookean FEM, beside the
    Neo-Hookean family net's rows."""
    from nnwarp.evaluate import generalization
    from nnwarp.nn.nets import load_shipped_net

    seen = []
    real = generalization.run_case

    def spy(model, load, level, methods, refine, material, *rest):
        seen.append((material, tuple(methods)))
        return real(model, load, level, methods, refine, material, *rest)

    monkeypatch.setattr(generalization, "run_case", spy)
    suite = generalization.run_suite(
        MESHES, quick=True, loads=("gravity",), levels=(0.1,), only=("T",),
        net=load_shipped_net("stvk"), material="stvk",
    )  # fmt: skip
    assert seen and all(m == "stvk" for m, _ in seen)
    assert not {"family", "substructured"} & set(seen[0][1]) and "nnwarp" in seen[0][1]
    assert generalization.to_json(suite)["material"] == "stvk"
    assert "family" not in suite["cases"][0]["methods"]


def test_the_family_candidate_is_kept_for_an_alias_of_neo_hookean():
    from nnwarp.evaluate.choice import candidate_nets

    assert set(candidate_nets("neohookean")) == {"nnwarp", "family"}


BEAM = ["compare", "beam", "--resolution", "6,2,2", "--frames", "2", "--quiet"]


def test_compare_takes_a_material_alias_beside_its_net_and_names_the_net(tmp_path, capsys):
    """--material neohookean --net neo-hookean was refused ("not 'neohookean'"); the
    reports named no net, so two nets' runs read alike."""
    out = tmp_path / "c.json"
    args = [*BEAM, "--material", "neohookean", "--net", "neo-hookean", "--json", str(out)]
    assert main(args) == 0
    result = json.loads(out.read_text())
    assert result["config"]["material"] == "neo-hookean"
    assert result["config"]["net_label"] == "neo-hookean"
    assert "NNWarp's net neo-hookean (float32)" in capsys.readouterr().out


def test_compare_refuses_before_the_long_work(tmp_path, capsys):
    """A material without a shipped net failed at the nnwarp row, after full FEM and every
    baseline; --choose-by without --net auto was recorded and ignored."""
    assert main([*BEAM, "--material", "linear"]) == 2
    captured = capsys.readouterr()
    assert "no shipped net for this material" in captured.err and "full FEM" not in captured.out
    args = ["compare", "beam", "--resolution", "6,2,2", "--static", "--choose-by", "residual"]
    assert main([*args, "--quiet"]) == 2
    assert "--choose-by is --net auto's choice among nets" in capsys.readouterr().err


def test_compare_computes_full_fems_reference_alone(tmp_path):
    """--methods full --out DIR (the reference paid for once) ended with "plot_errors:
    no method besides full FEM to plot", exit 2, and no --json."""
    out, json_path = tmp_path / "ref", tmp_path / "ref.json"
    assert main([*BEAM, "--methods", "full", "--out", str(out), "--json", str(json_path)]) == 0
    assert json_path.is_file() and (out / "compare.md").is_file()
    assert list(out.glob("full-*.npz")) and not (out / "errors.png").exists()


def test_a_substructured_row_under_net_auto_is_of_one_net(tmp_path):
    """Its pose was the family-net candidate's and its timed frames the chosen beam net's;
    now both are the family net's, named in its label, and its frames' stepping is said."""
    import numpy as np

    from nnwarp.evaluate.compare import CompareConfig, markdown_table, run_comparison
    from nnwarp.mesh.generate import beam_shape_domains
    from nnwarp.mesh.io import write_domains
    from nnwarp.mesh.load import load_mesh

    mesh, anchors = load_mesh("T", resolution=(8, 2, 2))
    path = tmp_path / "T.domains.txt"
    write_domains(path, np.asarray(beam_shape_domains("T", (8, 2, 2))))
    config = CompareConfig(static=True, young=2e3, timing_frames=3, domains=str(path))
    result = run_comparison(mesh, anchors, ["linear", "nnwarp"], config, "auto")
    row = result["methods"]["substructured"]
    assert row["net"] == "family" and "implicit-euler dt = 0.05" in row["timed_on"]
    table = markdown_table(result)
    assert "(family net)" in table and "ms / frame of the frames that settle it" in table
