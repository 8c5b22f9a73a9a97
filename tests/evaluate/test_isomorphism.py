"""The isomorphism study (paper Figs. 9-11): domain-graph verdicts, shared ground
truth, the study at a tiny size, its table and its command."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nnwarp.cli import main
from nnwarp.errors import ParameterError
from nnwarp.evaluate.accuracy import shape_fields, static_errors
from nnwarp.evaluate.isomorphism import (
    LINEAR,
    SHAPES_QUICK,
    T_RESOLUTION,
    domain_graph_of,
    markdown_table,
    parse_shapes,
    run_isomorphism_study,
    static_case,
    training_t,
    write_training_t,
)
from nnwarp.mesh.io import read_mesh
from nnwarp.mesh.load import beam_like
from nnwarp.nn.nets import load_shipped_net
from nnwarp.substructure.domains import is_isomorphic


@pytest.fixture(scope="module")
def nets() -> dict:
    return {"beam net": load_shipped_net("neo-hookean"), "T net": load_shipped_net("neo-hookean-T")}


def test_training_t_is_anchored_at_the_stem_far_end(tmp_path):
    mesh, anchors = training_t()
    assert (mesh.n_nodes, mesh.n_tets, len(anchors)) == (1025, 3840, 25)
    np.testing.assert_allclose(mesh.X.min(axis=0), [-3.0, -2.5, -0.5])
    np.testing.assert_allclose(mesh.X.max(axis=0), [3.0, 2.5, 0.5])
    assert np.allclose(mesh.X[anchors, 0], 3.0)
    # the crossbar (|y| > 0.5) is one stem width thick at the far end from the anchors
    bar = np.abs(mesh.X[:, 1]) > 0.5 + 1e-9
    assert mesh.X[bar, 0].max() == pytest.approx(-2.0)
    assert mesh.volume == pytest.approx(10.0)
    assert "1025 nodes, 3840 tets, 25 anchors" in write_training_t(tmp_path / "t")
    back = read_mesh(tmp_path / "t")
    np.testing.assert_allclose(back.X, mesh.X)
    np.testing.assert_array_equal(back.tets, mesh.tets)


@pytest.mark.parametrize(
    ("kind", "domains", "verdict"),
    [("T", 3, True), ("Y", 3, True), ("arrow", 3, True), ("cross", 4, False), ("L", 2, False)],
)
def test_domain_graph_verdicts(kind, domains, verdict):
    ref = domain_graph_of("T", T_RESOLUTION)
    assert sorted(ref.degree[v] for v in ref) == [1, 1, 2]
    g = domain_graph_of(kind, (18, 3, 3))
    assert g.number_of_nodes() == domains
    assert g.graph["root"] == 0  # the stem (the cross: its anchored lower part)
    assert is_isomorphic(g, ref) is verdict
    assert is_isomorphic(g, ref, rooted=True) is verdict


def test_static_case_matches_static_errors_for_each_net(nets):
    mesh, anchors = beam_like("Y", (12, 2, 2))
    spec = shape_fields(1)[1]
    rows = static_case(mesh, anchors, nets, spec, (0.3, 0.8))
    assert len(rows) == 2
    for name, net in nets.items():
        ref = static_errors(mesh, anchors, net, spec, (0.3, 0.8))
        for r, s in zip(rows, ref, strict=True):
            assert r["magnitude"] == pytest.approx(s.magnitude, rel=1e-12)
            assert r[LINEAR] == pytest.approx(s.err_linear, rel=1e-9)
            assert r[name] == pytest.approx(s.err_nnwarp, rel=1e-6)
            assert r[f"{name} converged"] == 1.0


def test_quick_study_rows_errors_and_table(nets):
    results = run_isomorphism_study(nets, SHAPES_QUICK, quick=True, frames=4)
    assert [r.kind for r in results] == ["T", "Y", "arrow", "cross"]
    assert [r.isomorphic for r in results] == [True, True, True, False]
    assert [r.domains for r in results] == [3, 3, 3, 4]
    for r in results:
        assert r.tets == 480 and r.static_cases == 2 and r.failed_static == 0
        assert set(r.static) == set(r.dynamic) == {LINEAR, "beam net", "T net"}
        for m in r.static:
            assert np.isfinite(r.static[m]["mean"]) and np.isfinite(r.dynamic[m]["mean"])
        # the -y load up to max |u| / r of about 1.5: linear is 50-60% off on average,
        # both nets well under half of that (measured 8-15%)
        assert 0.3 < r.static[LINEAR]["mean"] < 0.8, r
        for name in nets:
            assert r.static[name]["mean"] < 0.5 * r.static[LINEAR]["mean"], (name, r)
    table = markdown_table(results)
    lines = table.splitlines()
    assert len(lines) == 2 + 4 * 3
    assert lines[2].startswith("| T 12x2x2 | 480 | 3 | rooted | linear |")
    assert lines[-1].startswith("| cross 12x2x2 | 480 | 4 | no | T net |")


def test_parse_shapes_and_bad_input():
    assert parse_shapes("T:30x5x5, arrow:12x2x2") == [("T", (30, 5, 5)), ("arrow", (12, 2, 2))]
    for bad in ("V:3x3x3", "T:30x5", "T:30x0x5", "T"):
        with pytest.raises(ParameterError, match="KIND:AxBxC"):
            parse_shapes(bad)
    with pytest.raises(ParameterError, match="reserved"):
        run_isomorphism_study({LINEAR: load_shipped_net("neo-hookean")}, [("T", (12, 2, 2))])


def test_isomorphism_command(tmp_path, capsys):
    out = tmp_path / "iso.json"
    rc = main(
        ["isomorphism", "--shapes", "cross:12x2x2", "--quick", "--frames", "2", "--json", str(out)]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "| cross 12x2x2 | 480 | 4 | no | beam net |" in text
    shapes = json.loads(out.read_text())["shapes"]
    assert len(shapes) == 1 and shapes[0]["frames"] == 2 and not shapes[0]["isomorphic"]
    assert main(["isomorphism", "--shapes", "T:1x1"]) == 2


def test_dynamic_runs_take_the_damping_model_and_the_fix(nets):
    """With tangent damping full FEM keeps swinging where the rest-damped one settles,
    so the same NNWarp run is measured against another reference; the fix changes
    NNWarp's run and not linear's (at a load that bends the T: max |u| / r about 1.5)."""
    from nnwarp.evaluate.isomorphism import dynamic_case

    mesh, anchors = beam_like("T", (12, 2, 2))
    spec = shape_fields(0)[0]
    one = {"beam net": nets["beam net"]}
    runs = {
        (d, fix): dynamic_case(mesh, anchors, one, spec, 100.0, 40, damping=d, dynamics_fix=fix)
        for d, fix in (("rest", "none"), ("tangent", "none"), ("tangent", "warp-inertia"))
    }
    rest, tangent, fixed = runs.values()
    assert not np.allclose(rest["beam net"], tangent["beam net"], rtol=1e-3)
    np.testing.assert_allclose(tangent["linear"], fixed["linear"], rtol=1e-12)
    assert not np.allclose(tangent["beam net"], fixed["beam net"], rtol=1e-6)
    with pytest.raises(ParameterError, match="damping"):
        dynamic_case(mesh, anchors, one, spec, 2.0, 2, damping="viscous")
