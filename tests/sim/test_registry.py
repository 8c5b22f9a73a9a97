"""The registry, the set-up and the run loop: every method builds from one `Setup`, and
a new baseline or simulator is one file plus one registry line (the two examples of
docs/simulators.md, run exactly as written there)."""

from __future__ import annotations

import re
import types
from pathlib import Path

import numpy as np
import pytest

from nnwarp.errors import ParameterError, SimulationError
from nnwarp.evaluate.compare import CompareConfig, run_comparison
from nnwarp.evaluate.metrics import relative_l2
from nnwarp.fem.loads import Gravity
from nnwarp.mesh.load import load_mesh
from nnwarp.sim.registry import METHODS, Method, build
from nnwarp.sim.residual import setup_check
from nnwarp.sim.run import run_simulation
from nnwarp.sim.setup import YOUNG, Body, Setup, Stepping
from nnwarp.sim.simulator import Simulator

DOCS = Path(__file__).resolve().parents[2] / "docs" / "simulators.md"


def _doc_blocks(section: str) -> list[str]:
    """The python code blocks of one ``###`` section of docs/simulators.md."""
    text = DOCS.read_text()
    start = text.index(f"### {section}")
    end = text.find("\n#", start + 4)
    return re.findall(r"```python\n(.*?)```", text[start:end], flags=re.S)


def _module(name: str, code: str) -> types.ModuleType:
    module = types.ModuleType(name)
    exec(compile(code, f"docs/simulators.md:{name}", "exec"), module.__dict__)  # noqa: S102
    return module


@pytest.fixture
def beam_setup():
    mesh, anchors = load_mesh("beam", resolution=(8, 2, 2))
    return Setup(Body(mesh, anchors, young=2e3))


def test_every_method_builds_from_one_setup_and_follows_the_protocol(beam_setup) -> None:
    f = beam_setup.forces()
    poses = {}
    for name in METHODS:
        sim = build(name, beam_setup)
        assert isinstance(sim, Simulator), name
        result = run_simulation(sim, f, 2)
        assert result.frames == 2 and result.seconds.shape == (2,)
        assert np.isfinite(result.state.u).all() and np.abs(result.state.u).max() > 0, name
        u, converged = sim.equilibrium(f)
        assert u.shape == (beam_setup.mesh.n_nodes, 3) and converged, name
        np.testing.assert_array_equal(u[beam_setup.anchors], 0.0)
        poses[name] = u
        sim.close()
    # The equilibria are the methods' own: full FEM's balances the set-up's material
    # (the physics check), and at this bending (tip 3.6 on a length of 6) the others
    # sit where they should against it, measured: co-rotational 3.0 %, NNWarp 8.7 %,
    # the warps 15-21 %, force-rotated linear 32 %, linear 36 %.
    assert setup_check(beam_setup).static(poses["full"], f).relative < 1e-8
    err = {k: relative_l2(u, poses["full"]) for k, u in poses.items()}
    assert err["corotational"] < 0.05 and err["nnwarp"] < 0.10, err
    assert err["nnwarp"] < 0.5 * err["rotated"], err  # the net, not only the rotation
    assert err["nnwarp"] < min(err["modal"], err["rotation-strain"]) < err["linear"], err
    assert err["linear"] > 0.3, err
    with pytest.raises(ParameterError, match="unknown method"):
        build("no-such-method", beam_setup)
    with pytest.raises(ParameterError, match="runs NNWarp's step only"):
        from nnwarp.sim.simulator import BuildOptions

        build("linear", beam_setup, BuildOptions(device="cuda"))


def test_the_setup_validates_and_gravity_takes_the_body_density() -> None:
    mesh, anchors = load_mesh("beam", resolution=(6, 2, 2))
    heavy = Setup(Body(mesh, anchors, density=1000.0))
    passed = Setup(Body(mesh, anchors, density=1000.0), loads=(Gravity(density=1000.0),))
    np.testing.assert_allclose(heavy.forces(), passed.forces(), rtol=1e-15)
    np.testing.assert_allclose(heavy.forces().sum(axis=0)[1], -9.81 * 1000.0 * mesh.volume)
    # the static field is the same whether or not the load repeats the density
    a, _ = build("linear", heavy).equilibrium(heavy.forces())
    b, _ = build("linear", passed).equilibrium(passed.forces())
    np.testing.assert_allclose(a, b, rtol=1e-12)
    assert Body(mesh, anchors).young == YOUNG
    for bad, match in (
        (dict(young=-1.0), "Young"),
        (dict(poisson=0.5), "Poisson"),
        (dict(density=0.0), "density"),
        (dict(material="rubber"), "unknown material"),
    ):
        with pytest.raises(ParameterError, match=match):
            Body(mesh, anchors, **bad)
    with pytest.raises(ParameterError, match="not a node"):
        Body(mesh, np.array([mesh.n_nodes]))
    with pytest.raises(ParameterError, match="dt"):
        Stepping(dt=0.0)
    with pytest.raises(ParameterError, match="integrator"):
        Stepping(integrator="rk4")
    with pytest.raises(ParameterError, match="damping"):
        Stepping(damping="k0")


def test_the_documented_warping_baseline_is_one_file_and_one_line(monkeypatch) -> None:
    code, line = _doc_blocks("Adding a warping baseline")
    rotation_warp = _module("rotation_warp", code)
    method = eval(line.strip(), {"Method": Method, "rotation_warp": rotation_warp})  # noqa: S307
    monkeypatch.setitem(METHODS, method.name, method)
    mesh, anchors = load_mesh("beam", resolution=(12, 2, 2))
    config = CompareConfig(young=2e3, static=True, timing_frames=2)
    result = run_comparison(mesh, anchors, ["linear", "rotation-warp", "modal"], config)
    rows = result["methods"]
    assert list(rows) == ["linear", "modal", "full", "rotation-warp"]  # registry order
    # a rotation of each node's linear displacement: the same |u| per node, turned
    u, a = result["final"]["rotation-warp"], result["final"]["linear"]
    np.testing.assert_allclose(np.linalg.norm(u, axis=1), np.linalg.norm(a, axis=1), rtol=1e-9)
    assert np.abs(u - a).max() > 0.1 * np.abs(a).max()
    assert rows["rotation-warp"]["mean_error"] > 0 and rows["rotation-warp"]["residual"] > 0
    # a registered warping baseline: weighed against NNWarp like the paper's
    assert result["summary"]["best_baseline"] in ("rotation-warp", "modal")


def test_the_documented_simulator_is_one_file_and_one_line(monkeypatch) -> None:
    code, line = _doc_blocks("Adding a simulator")
    explicit = _module("explicit", code)
    method = eval(line.strip(), {"Method": Method, "explicit": explicit})  # noqa: S307
    monkeypatch.setitem(METHODS, method.name, method)
    mesh, anchors = load_mesh("beam", resolution=(6, 2, 2))
    # Undamped, tiny steps: the explicit run follows undamped Newmark's linear run.
    fine = Setup(Body(mesh, anchors, young=2e3), Stepping("newmark", 1e-4, (0.0, 0.0)))
    f = fine.forces()
    ours = run_simulation(build("explicit", fine), f, 200).state.u
    reference = run_simulation(build("linear", fine), f, 200).state.u
    assert np.linalg.norm(ours - reference) < 0.02 * np.linalg.norm(reference)
    # Past the stability limit the run loop stops it, saying when and why.
    coarse = Setup(Body(mesh, anchors, young=2e3), Stepping("newmark", 0.05, (0.0, 0.0)))
    with pytest.raises(SimulationError, match="unstable .time step too large"):
        run_simulation(build("explicit", coarse), coarse.forces(), 200)
