"""Scenes check every frame against the material: residuals in the result, the VTU and
the CLI's JSON; [method] refine and max_residual with its three policies."""

from __future__ import annotations

import json
import warnings

import meshio
import numpy as np
import pytest

from nnwarp.cli import main
from nnwarp.errors import ParameterError
from nnwarp.scene import Scene, run_scene
from nnwarp.sim.dynamics_fix import DEFAULT_FIX
from nnwarp.sim.run import run_simulation


def scene(tmp_path, **method) -> Scene:
    return Scene.from_dict(
        {
            "mesh": {"generator": "beam", "resolution": [8, 2, 2]},
            "material": {"young": 2000.0},
            "method": {"name": "nnwarp", **method},
            "output": {"folder": str(tmp_path / "out"), "frames": 6},
        }
    )


def test_every_frame_is_checked_and_refinement_lowers_the_residual(tmp_path):
    plain = run_scene(scene(tmp_path / "a"), progress=False)
    refined = run_scene(scene(tmp_path / "b", refine=3), progress=False)
    assert len(plain.residuals) == plain.frames == 6
    assert max(plain.residuals) > 1e-2  # NNWarp's step is not the nonlinear step
    assert max(refined.residuals) < 1e-4 < max(plain.residuals) * 1e-2
    vtu = meshio.read(tmp_path / "a" / "out" / "frame_00005.vtu")
    assert vtu.point_data["residual"].shape == (len(vtu.points),)
    assert np.all(vtu.point_data["residual"] >= 0)


def test_max_residual_policies(tmp_path):
    with pytest.warns(UserWarning, match="max_residual"):
        warned = run_scene(scene(tmp_path / "w", max_residual=1e-3), progress=False)
    assert warned.frames == 6 and warned.over_threshold >= 1 and warned.stopped is None
    stopped = run_scene(
        scene(tmp_path / "s", max_residual=1e-3, on_residual="stop"), progress=False
    )
    assert stopped.stopped and "max_residual" in stopped.stopped
    assert stopped.frames == len(stopped.residuals) < 6
    # the figures are the written frames' (the stopping frame, not written, was counted
    # as over the threshold beside residuals all below it)
    assert stopped.over_threshold == sum(r > 1e-3 for r in stopped.residuals)
    fixed = run_scene(
        scene(tmp_path / "r", max_residual=1e-3, on_residual="refine"), progress=False
    )
    assert fixed.frames == 6 and fixed.over_threshold >= 1
    assert max(fixed.residuals) < 1e-3


def test_bad_method_settings_are_refused(tmp_path):
    with pytest.raises(ParameterError, match="refine"):
        scene(tmp_path, refine=-1)
    with pytest.raises(ParameterError, match="on_residual"):
        scene(tmp_path, on_residual="panic")
    with pytest.raises(ParameterError, match="max_residual"):
        scene(tmp_path, max_residual=0.0)
    with pytest.raises(ParameterError, match="NNWarp's steps"):
        Scene.from_dict({"method": {"name": "linear", "refine": 2}})


def test_simulate_cli_reports_the_check(tmp_path, capsys):
    out = tmp_path / "run.json"
    args = ["simulate", "--mesh", "beam", "--frames", "3", "--young", "2000", "--quiet"]
    code = main([*args, "--out", str(tmp_path / "f"), "--refine", "2", "--json", str(out)])
    assert code in (0, None)
    assert "physics check: relative step residual" in capsys.readouterr().out
    figures = json.loads(out.read_text())
    assert len(figures["residuals"]) == 3 and figures["residual_max"] < 1e-3
    code = main(
        [*args, "--out", str(tmp_path / "g"), "--max-residual", "1e-6", "--on-residual", "stop"]
    )
    assert code == 1
    capsys.readouterr()
    # refined frames are counted as they were before their refinement, and said so
    refine = ["--max-residual", "1e-3", "--on-residual", "refine"]
    assert main([*args, "--out", str(tmp_path / "h"), *refine]) in (0, None)
    said = capsys.readouterr().out
    assert "frame(s) over max_residual before their refinement" in said


def test_dynamics_fix_from_the_scene_and_the_command_line(tmp_path, capsys):
    from nnwarp.scene import build_simulator

    fixed = scene(tmp_path / "e", dynamics_fix="warp-energy")
    assert Scene.from_dict(fixed.to_dict()) == fixed  # written back as read
    sim = build_simulator(fixed).simulator
    assert sim.dynamics_fix is not None and sim.dynamics_fix.name == "warp-energy"
    default = build_simulator(scene(tmp_path / "p")).simulator  # "auto": the default fix
    assert default.dynamics_fix is not None and default.dynamics_fix.name == DEFAULT_FIX
    # a scene's NNWarp runs its net and its step's factor in float64
    assert default.net_dtype == np.float64 and default.linear.factor_dtype == np.float64
    paper = scene(tmp_path / "n", dynamics_fix="none")
    assert getattr(build_simulator(paper).simulator, "dynamics_fix", None) is None
    linear = Scene.from_dict({"method": {"name": "linear", "dynamics_fix": "auto"}})
    assert linear.method.dynamics_fix == "auto"  # "auto" is no fix for the other methods
    # the fix changes NNWarp's run once the warped body moves faster than the linear
    # model (measured: 0 for the first 30 frames of this sag, 6.8 % at frame 100)
    runs = {}
    for fix in ("none", "warp-energy"):
        long = Scene.from_dict(
            {
                **fixed.to_dict(),
                "method": {"name": "nnwarp", "dynamics_fix": fix},
                "integrator": {"rayleigh": [1.0, 0.01]},
                "output": {"folder": str(tmp_path / fix), "frames": 100},
            }
        )
        runs[fix] = build_simulator(long)
    a, b = (run_simulation(r.simulator, r.forces, 100).state.u for r in runs.values())
    assert 0.02 < np.linalg.norm(a - b) / np.linalg.norm(a) < 0.3
    with pytest.raises(ParameterError, match="dynamics_fix must be one of"):
        scene(tmp_path, dynamics_fix="faster")
    with pytest.raises(ParameterError, match="corrects NNWarp's dynamics"):
        Scene.from_dict({"method": {"name": "linear", "dynamics_fix": "warp-energy"}})
    args = ["simulate", "--mesh", "beam", "--frames", "2", "--young", "2000", "--quiet"]
    code = main([*args, "--out", str(tmp_path / "c"), "--dynamics-fix", "warp-energy"])
    assert code in (0, None)


def soft_sag(tmp_path, name, **method) -> Scene:
    """A beam so soft (E = 20) that NNWarp's frames nearly invert elements as it sags."""
    return Scene.from_dict(
        {
            "mesh": {"generator": "beam", "resolution": [12, 2, 2]},
            "material": {"young": 20.0},
            "method": {"name": name, **method},
            "integrator": {"dt": 0.05},
            "output": {"folder": str(tmp_path / name), "frames": 30},
        }
    )


def test_a_run_with_nearly_inverted_elements_is_warned_about(tmp_path):
    """NNWarp's frames of the soft beam reach elements with J < 0.1 (measured: 30, from
    frame 18 on; full FEM none), which simulate only counted: now a warning names them
    and the cure, and the refined run (none) and full FEM are not warned about."""
    with pytest.warns(UserWarning, match=r"nearly inverted elements.*refine its steps") as w:
        plain = run_scene(soft_sag(tmp_path, "nnwarp"), progress=False)
    assert max(plain.inverted) > 0 and "at most" in str(w[0].message)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        refined = run_scene(soft_sag(tmp_path / "r", "nnwarp", refine=3), progress=False)
        full = run_scene(soft_sag(tmp_path, "full"), progress=False)
    assert max(refined.inverted) == 0 == max(full.inverted)


def newmark_scene(tmp_path, method: str) -> Scene:
    return Scene.from_dict(
        {
            "mesh": {"generator": "beam", "resolution": [8, 2, 2]},
            "material": {"young": 2000.0},
            "method": {"name": method},
            "integrator": {"name": "newmark"},
            "output": {"folder": str(tmp_path / method), "frames": 4},
        }
    )


@pytest.mark.parametrize("method", ["nnwarp", "rotated", "modal"])
def test_a_warped_state_under_newmark_moves_as_newmark_says(tmp_path, method):
    """A warped body's velocity and acceleration under Newmark are the linear model's
    plus the rates of the warp's correction: they were the implicit-Euler difference
    (u1 - u0) / dt and the linear model's acceleration, half the velocity after the
    first step, so the physics check read the beam's accurate frames as 0.97-1.84 off
    (linear elasticity's 5e-4-9e-3) and ``on_residual = "stop"`` ended good runs at
    frame 1."""
    from nnwarp.scene import build_simulator

    result = run_scene(newmark_scene(tmp_path, method), progress=False)
    linear = run_scene(newmark_scene(tmp_path, "linear"), progress=False)
    assert max(result.residuals) < 0.1 and max(linear.residuals) < 0.02
    built = build_simulator(newmark_scene(tmp_path, method))
    sim, f = built.simulator, built.forces
    dt = sim.linear.integrator.dt
    state = sim.init_state()
    for _ in range(3):
        new = sim.step(state, f)
        c0, c1 = state.u - state.aux["u_linear"], new.u - new.aux["u_linear"]
        rate = (c1 - c0) / dt
        np.testing.assert_allclose(new.v, new.aux["v_linear"] + rate, rtol=1e-12, atol=1e-14)
        lag = rate - (state.v - state.aux["v_linear"])
        np.testing.assert_allclose(new.acc, new.aux["acc_linear"] + lag / dt, atol=1e-9)
        state = new
    assert np.abs(state.v).max() > 0.1


def test_a_jump_in_the_warp_under_newmark_is_forgotten():
    """Newmark's update of the warped trajectory itself (v1 = 2 (u1 - u0) / dt - v0) kept
    a one-off jump of the warp, as nodes leave the net's coverage on the mirrored beam
    (frames 27-30), as a mode that never decays: the velocity stayed 37 % off full FEM's
    and the acceleration reached 1.5e4 (full FEM's: 4.6). The linear model's rates plus
    the correction's backward differences forget it in a step."""
    from nnwarp.mesh.load import load_mesh
    from nnwarp.sim.registry import build
    from nnwarp.sim.setup import Body, Setup, Stepping

    mesh, anchors = load_mesh("beam", resolution=(12, 2, 2), split="mirrored")
    setup = Setup(Body(mesh, anchors, young=2e3), Stepping(integrator="newmark", dt=0.01))
    f = setup.forces()
    full, nnwarp = build("full", setup), build("nnwarp", setup)
    a, b = full.init_state(), nnwarp.init_state()
    clamped, worst = 0, 0.0
    for k in range(40):
        a, b = full.step(a, f), nnwarp.step(b, f)
        clamped = max(clamped, nnwarp.extrapolated)
        if k >= 33:
            worst = max(worst, float(np.linalg.norm(b.v - a.v) / np.linalg.norm(a.v)))
    assert clamped > 10  # the jump: nodes clamped to the net's coverage, then not
    assert np.linalg.norm(b.u - a.u) / np.linalg.norm(a.u) < 0.02
    assert worst < 0.05
    assert np.abs(b.acc).max() < 3 * np.abs(a.acc).max()


def test_a_frame_refined_for_its_residual_moves_as_its_integrator_says(tmp_path):
    """``on_residual = "refine"`` kept the unrefined acceleration and v = (u - u0) / dt:
    under Newmark its frames were 8-12 % off full FEM while the check read 1e-7 (each
    later step solved exactly, from a wrong state); now they are those of --refine."""
    by_residual = run_scene(
        Scene.from_dict(
            {
                "mesh": {"generator": "beam", "resolution": [8, 2, 2]},
                "material": {"young": 2000.0},
                "method": {"name": "nnwarp", "max_residual": 1e-12, "on_residual": "refine"},
                "integrator": {"name": "newmark"},
                "output": {"folder": str(tmp_path / "m"), "frames": 8},
            }
        ),
        progress=False,
    )
    run_scene(newmark_scene(tmp_path / "f", "full").with_overrides(frames=8), progress=False)
    assert by_residual.over_threshold >= 1
    last = "frame_00007.vtu"
    u_full = meshio.read(tmp_path / "f" / "full" / last).point_data["displacement"]
    u_ref = meshio.read(tmp_path / "m" / last).point_data["displacement"]
    assert np.linalg.norm(u_ref - u_full) / np.linalg.norm(u_full) < 1e-4


def test_a_residual_at_the_materials_round_off_is_said_so_and_not_acted_on(tmp_path, capsys):
    """A linear beam at E = 1e20 under gravity read a relative residual of 3.8e3 at every
    frame, the round-off of its Neo-Hookean forces (their floor is eps (mu + lam) over a
    load of 1): it was warned or stopped as far from equilibrium. The floor is reported,
    and such frames are not acted on; a real run's floor is far below its residual."""
    stiff = Scene.from_dict(
        {
            "mesh": {"generator": "beam", "resolution": [8, 2, 2]},
            "material": {"young": 1e20},
            "method": {"name": "linear", "max_residual": 0.1, "on_residual": "stop"},
            "output": {"folder": str(tmp_path / "stiff"), "frames": 3},
        }
    )
    done = run_scene(stiff, progress=False)
    figures = done.summary()
    assert done.stopped is None and done.frames == 3 and done.over_threshold == 0
    assert not figures["residual_resolved"] and min(done.residuals) > 0.1
    assert figures["residual_max"] < 10 * figures["residual_floor"]
    normal = run_scene(scene(tmp_path / "n"), progress=False).summary()
    assert normal["residual_resolved"] and normal["residual_floor"] < 1e-6 * normal["residual_max"]
    assert main(["simulate", "--mesh", "beam", "--young", "1e20", "--method", "linear",
                 "--frames", "2", "--out", str(tmp_path / "cli"), "--quiet"]) == 0  # fmt: skip
    assert "round-off of the material's internal forces" in capsys.readouterr().out


def test_an_interrupt_in_a_frames_write_keeps_no_figure_of_that_frame(tmp_path, monkeypatch):
    """Ctrl-C while frame 5's VTU was written kept its residual: 6 residuals for 5
    frames, and residual_max_frame could name a frame that was not written."""
    from nnwarp.sim.recording import FrameWriter

    real = FrameWriter.write
    calls = []

    def write(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 6:
            raise KeyboardInterrupt
        return real(self, *args, **kwargs)

    monkeypatch.setattr(FrameWriter, "write", write)
    scene = Scene.from_dict({"method": {"name": "linear"}, "output": {"frames": 20}})
    scene = scene.with_overrides(folder=str(tmp_path / "out"))
    with pytest.raises(KeyboardInterrupt) as stop:
        run_scene(scene)
    done = stop.value.scene_result
    summary = done.summary()
    assert done.frames == 5 and len(summary["residuals"]) == 5
    assert summary["residual_max_frame"] < 5


def test_a_gif_ends_with_the_last_frame(tmp_path, monkeypatch):
    """A GIF keeps every stride-th frame; with a frame count that is not a multiple of
    the stride, the last frame was left out of it."""
    import nnwarp.render.offscreen as offscreen

    drawn = {}

    def render_gif(mesh, us, out, **kwargs):
        drawn["last"] = us[-1]
        drawn["count"] = len(us)
        return out

    monkeypatch.setattr(offscreen, "render_gif", render_gif)
    scene = Scene.from_dict({"method": {"name": "linear"}, "output": {"frames": 101, "gif": True}})
    result = run_scene(scene.with_overrides(folder=str(tmp_path / "out")))
    last = meshio.read(sorted((tmp_path / "out").glob("*.vtu"))[-1]).point_data["displacement"]
    assert drawn["count"] == 51 and result.frames == 101
    np.testing.assert_allclose(drawn["last"], last, rtol=1e-6, atol=1e-12)
