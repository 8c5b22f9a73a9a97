"""Numerical faults: blow-up detection and interrupt safety of `run_simulation`, and the
retries of `solve_static` before it gives up.

Blow-ups are staged with small fake simulators (a NaN at a chosen frame, a velocity that
grows tenfold a frame, a Ctrl-C inside a step or inside the writer), so the tests say
exactly which frame must fail and which frames must be on disk.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

import nnwarp.sim.full as full_module
from nnwarp.errors import ConvergenceError, ParameterError, SimulationError
from nnwarp.fem.assembly import ElasticBody
from nnwarp.fem.loads import Gravity
from nnwarp.fem.materials import NeoHookean
from nnwarp.mesh.anchors import anchors_where
from nnwarp.mesh.generate import box_beam
from nnwarp.sim.full import solve_static
from nnwarp.sim.integrators import ImplicitEuler
from nnwarp.sim.linear import LinearSimulator
from nnwarp.sim.recording import FrameWriter
from nnwarp.sim.run import run_simulation
from nnwarp.sim.state import State
from nnwarp.solvers.newton import NewtonOptions


@pytest.fixture(scope="module")
def cube():
    return box_beam(size=(1.0, 1.0, 1.0), resolution=(1, 1, 1))


class FakeSimulator:
    """Moves every node by 0.01 a frame; optional NaN, velocity growth or Ctrl-C.

    Parameters
    ----------
    n : nodes; nan_at : frame whose state holds a NaN; growth : velocity factor a frame;
    interrupt_at : frame whose step raises KeyboardInterrupt.
    """

    def __init__(
        self,
        n: int,
        nan_at: int | None = None,
        growth: float = 1.0,
        interrupt_at: int | None = None,
    ) -> None:
        self.n, self.nan_at, self.growth, self.interrupt_at = n, nan_at, growth, interrupt_at
        self.frames = 0

    def init_state(self) -> State:
        z = np.zeros((self.n, 3))
        return State(z, np.ones((self.n, 3)), z.copy())

    def step(self, state: State, forces: np.ndarray) -> State:
        k = self.frames
        self.frames += 1
        if k == self.interrupt_at:
            raise KeyboardInterrupt
        u = state.u + 0.01
        if k == self.nan_at:
            u[2, 1] = np.nan
        return State(u, self.growth * state.v, state.acc, state.time + 0.1)

    def kinetic_energy(self, state: State) -> float:
        return 0.5 * float(np.sum(state.v**2))


def pvd_files(writer: FrameWriter) -> list[str]:
    root = ET.parse(writer.pvd_path).getroot()
    return [d.attrib["file"] for d in root.iter("DataSet")]


def test_nan_at_frame_5_stops_and_keeps_the_written_frames(cube, tmp_path: Path) -> None:
    writer = FrameWriter(cube, tmp_path / "out", name="run")
    sim = FakeSimulator(cube.n_nodes, nan_at=5)
    with pytest.raises(
        SimulationError, match=r"frame 5: displacement of node 2 is not finite"
    ) as info:
        run_simulation(sim, np.zeros((cube.n_nodes, 3)), 10, writer=writer)
    assert info.value.frame == 5
    assert isinstance(info.value, RuntimeError)
    files = pvd_files(writer)
    assert files == [f"run_{k:05d}.vtu" for k in range(5)]
    assert all((writer.folder / f).is_file() for f in files)
    assert not (writer.folder / "run_00005.vtu").exists()


def test_the_index_formats_each_frame_once_and_lists_every_frame(cube, tmp_path, monkeypatch):
    """Every write rewrote the index from all entries, formatting each again: 9 ms a
    frame at 3,000 frames (quadratic). Each entry is now formatted once, and the index
    after every write still lists every frame with its time."""
    from nnwarp.sim import recording

    calls = []
    quote = recording.quoteattr
    monkeypatch.setattr(recording, "quoteattr", lambda s: calls.append(s) or quote(s))
    writer = FrameWriter(cube, tmp_path / "out", name="run")
    for k in range(30):
        writer.write(0.5 * k, np.zeros((cube.n_nodes, 3)))
        assert pvd_files(writer) == [f"run_{i:05d}.vtu" for i in range(k + 1)]
    assert len(calls) == 30
    times = [float(d.attrib["timestep"]) for d in ET.parse(writer.pvd_path).iter("DataSet")]
    assert times == [0.5 * k for k in range(30)]


def test_runaway_kinetic_energy_stops_the_run(cube) -> None:
    """Velocity x10 a frame: KE x100, past 1e3 x the initial energy at frame 1."""
    sim = FakeSimulator(cube.n_nodes, growth=10.0)
    with pytest.raises(SimulationError, match=r"frame 1: kinetic energy .* exceeds 1000 x") as info:
        run_simulation(sim, np.zeros((cube.n_nodes, 3)), 10)
    assert info.value.frame == 1
    # Finiteness only: the same run goes on until it overflows.
    sim = FakeSimulator(cube.n_nodes, growth=10.0)
    result = run_simulation(sim, np.zeros((cube.n_nodes, 3)), 10, energy_growth=None)
    assert result.frames == 10 and result.kinetic_energy[-1] > 1e20


def test_ctrl_c_in_a_step_leaves_a_consistent_pvd(cube, tmp_path: Path) -> None:
    writer = FrameWriter(cube, tmp_path / "out", name="run")
    sim = FakeSimulator(cube.n_nodes, interrupt_at=3)
    with pytest.raises(KeyboardInterrupt):
        run_simulation(sim, np.zeros((cube.n_nodes, 3)), 10, writer=writer)
    assert pvd_files(writer) == [f"run_{k:05d}.vtu" for k in range(3)]


def test_ctrl_c_inside_the_writer_leaves_a_consistent_pvd(
    cube, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An interrupt after frame 2's VTU but before its PVD update: the index is redone."""
    writer = FrameWriter(cube, tmp_path / "out", name="run")
    original = writer._write_pvd
    calls = {"n": 0}

    def flaky() -> None:
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        original()

    monkeypatch.setattr(writer, "_write_pvd", flaky)
    with pytest.raises(KeyboardInterrupt):
        run_simulation(FakeSimulator(cube.n_nodes), np.zeros((cube.n_nodes, 3)), 10, writer=writer)
    files = pvd_files(writer)
    assert files == [f"run_{k:05d}.vtu" for k in range(3)]
    assert all((writer.folder / f).is_file() for f in files)


def test_forces_callable_and_parameters(cube) -> None:
    seen: list[int] = []

    def forces(k: int, state: State) -> np.ndarray:
        seen.append(k)
        return np.zeros((cube.n_nodes, 3))

    result = run_simulation(FakeSimulator(cube.n_nodes), forces, 4)
    assert seen == [0, 1, 2, 3] and result.frames == 4
    assert result.state.time == pytest.approx(0.4)
    with pytest.raises(ParameterError, match="frames must be an integer >= 0"):
        run_simulation(FakeSimulator(cube.n_nodes), forces, -1)
    with pytest.raises(ParameterError, match="energy_growth must be a finite number > 1"):
        run_simulation(FakeSimulator(cube.n_nodes), forces, 1, energy_growth=1.0)


def test_a_real_linear_run_is_not_flagged(tmp_path: Path) -> None:
    """An undamped cantilever released under gravity swings without a false alarm."""
    mesh = box_beam(size=(4.0, 1.0, 1.0), resolution=(4, 1, 1))
    sim = LinearSimulator(mesh, anchors_where(mesh, "x < -1.9"), integrator=ImplicitEuler(0.01))
    f = Gravity().nodal_forces(mesh.X, sim.body.node_volume)
    writer = FrameWriter(mesh, tmp_path, name="lin")
    result = run_simulation(sim, f, 40, writer=writer)
    assert result.frames == 40 and len(pvd_files(writer)) == 40
    assert result.kinetic_energy.max() > 0 and np.isfinite(result.state.u).all()
    assert result.kinetic_energy.max() <= result.energy_budget


# --------------------------------------------------------------------------------------
# solve_static: stricter line search and smaller load steps before it gives up
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def hard_beam() -> tuple[ElasticBody, np.ndarray]:
    """A soft Neo-Hookean cantilever under a load that bends it far past its length/4."""
    mesh = box_beam(size=(4.0, 1.0, 1.0), resolution=(4, 1, 1), center=(2.0, 0.0, 0.0))
    anchors = np.flatnonzero(mesh.X[:, 0] <= 1e-9)
    body = ElasticBody(mesh, NeoHookean.from_young_poisson(1e4, 0.3), anchors, 1.0)
    return body, Gravity(density=1000.0).nodal_forces(mesh.X, body.node_volume)


@pytest.fixture
def spy(monkeypatch: pytest.MonkeyPatch) -> list[tuple[float, float, bool]]:
    """Records (c2, load scale, converged) of every Newton solve of solve_static."""
    calls: list[tuple[float, float, bool]] = []
    original = full_module.newton_minimize

    def recording(objective, x0, force_scale, options, factor, callback=None):  # noqa: ANN001, ANN202
        try:
            result = original(
                objective,
                x0,
                force_scale=force_scale,
                options=options,
                factor=factor,
                callback=callback,
            )
        except ConvergenceError:
            calls.append((options.c2, force_scale, False))
            raise
        calls.append((options.c2, force_scale, True))
        return result

    monkeypatch.setattr(full_module, "newton_minimize", recording)
    return calls


def test_failing_increment_is_retried_strictly_then_halved(hard_beam, spy) -> None:
    body, f = hard_beam
    u, result = solve_static(body, f, options=NewtonOptions(max_iter=6))
    # The first full-load solve fails, is retried with c2 = 0.1 at the same load, then
    # the increment is halved.
    assert spy[0][:2] == (0.9, spy[1][1]) and spy[1][0] == 0.1 and not spy[0][2]
    assert spy[2][1] == pytest.approx(spy[0][1] / 2)
    # The strict search runs only right after the default one failed at the same load,
    # and somewhere it converged where the default one had not.
    strict = [k for k, c in enumerate(spy) if c[0] == 0.1]
    assert all(spy[k - 1][0] == 0.9 and spy[k - 1][1] == spy[k][1] for k in strict)
    assert all(not spy[k - 1][2] for k in strict)
    assert any(spy[k][2] for k in strict)
    # The answer is an equilibrium of the full load, and it is far from linear.
    asm = body.assembler
    residual = asm.restrict(body.internal_forces(u) - f)
    assert np.linalg.norm(residual) <= 1e-5 * np.linalg.norm(asm.restrict(f))
    assert np.abs(u).max() > 4.0
    assert spy[-1][1] == pytest.approx(np.linalg.norm(asm.restrict(f)))


def test_hopeless_solve_raises_with_history_after_all_retries(hard_beam, spy) -> None:
    body, f = hard_beam
    with pytest.raises(
        ConvergenceError, match=r"increments of 1/4 \(6 Newton solves failed"
    ) as info:
        solve_static(body, f, options=NewtonOptions(max_iter=2), max_substeps=4)
    assert len(info.value.history) == 3  # x0 and two iterations of the last attempt
    assert [c[0] for c in spy] == [0.9, 0.1] * 3 and not any(c[2] for c in spy)


def test_a_huge_load_stops_at_the_displacement_limit(tmp_path: Path) -> None:
    """Linear FEM answers any load, however absurd, with finite displacements and little
    kinetic energy; the run stops once a node moves 10 x the model's size."""
    mesh = box_beam(size=(4.0, 1.0, 1.0), resolution=(4, 1, 1))
    sim = LinearSimulator(mesh, anchors_where(mesh, "x < -1.9"), integrator=ImplicitEuler(0.01))
    f = Gravity((0.0, -1e5, 0.0)).nodal_forces(mesh.X, sim.body.node_volume)
    writer = FrameWriter(mesh, tmp_path, name="lin")
    size = float(np.linalg.norm([4.0, 1.0, 1.0]))
    with pytest.raises(
        SimulationError, match=r"displacement of node \d+ is .* more than 10 x"
    ) as e:
        run_simulation(sim, f, 40, writer=writer)
    k = e.value.frame
    assert k > 0 and f"model's size {size:.6g}" in str(e.value)
    assert pvd_files(writer) == [f"lin_{i:05d}.vtu" for i in range(k)]
    result = run_simulation(sim, f, k + 1, displacement_limit=None)
    assert np.abs(result.state.u).max() > 10 * size
    with pytest.raises(ParameterError, match="displacement_limit must be a finite number > 0"):
        run_simulation(sim, f, 1, displacement_limit=0.0)


def test_steps_run_under_the_simulators_blas_thread_count() -> None:
    """`run_simulation` steps a linear-solve simulator with one BLAS thread (its
    ``blas_threads``), and leaves the limit as it was afterwards."""
    from threadpoolctl import threadpool_info

    from nnwarp.sim.state import State

    def blas_threads() -> list[int]:
        return [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]

    seen: list[list[int]] = []

    class Probe:
        blas_threads = 1

        def init_state(self) -> State:
            return State.at_rest(2)

        def step(self, state: State, forces: np.ndarray) -> State:
            seen.append(blas_threads())
            return State(state.u, state.v, state.acc, state.time + 0.1)

    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=2, user_api="blas"):  # what a 2-core machine starts with
        before = blas_threads()
        if not before or max(before) < 2:
            pytest.skip("this BLAS cannot run two threads here")
        run_simulation(Probe(), np.zeros((2, 3)), 2, displacement_limit=None)
        assert blas_threads() == before
    assert seen and all(n == [1] * len(n) for n in seen)


def test_a_warped_step_called_directly_holds_itself_to_one_blas_thread(authors_beam) -> None:  # noqa: ANN001
    """A script's own loop of ``sim.step`` (no `run_simulation`) gets the one BLAS thread
    of NNWarp's and the reduced step too (`blas_at_most`), and the limit is set back."""
    from threadpoolctl import threadpool_info, threadpool_limits

    from nnwarp.fem.loads import Gravity
    from nnwarp.nn.nets import load_shipped_net
    from nnwarp.sim.nnwarp import NNWarpSimulator
    from nnwarp.sim.reduced import ReducedNNWarpSimulator

    def blas_threads() -> list[int]:
        return [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]

    mesh, anchors = authors_beam
    net = load_shipped_net("neo-hookean")
    f = Gravity().nodal_forces(mesh.X, mesh.node_volumes)
    for sim in (
        NNWarpSimulator(mesh, anchors, net),
        ReducedNNWarpSimulator(mesh, anchors, net, r=6),
    ):
        seen: list[list[int]] = []
        plain = sim.warp_under  # the warp of a step's new pose

        def spy(a: np.ndarray, f: np.ndarray, plain=plain, seen=seen) -> np.ndarray:  # noqa: ANN001
            seen.append(blas_threads())
            return plain(a, f)

        sim.warp_under = spy
        with threadpool_limits(limits=2, user_api="blas"):
            before = blas_threads()
            if not before or max(before) < 2:
                pytest.skip("this BLAS cannot run two threads here")
            state = sim.init_state()
            for _ in range(2):
                state = sim.step(state, f)
            assert blas_threads() == before
        assert len(seen) == 2 and all(n == [1] * len(n) for n in seen)
        assert np.abs(state.u).max() > 0
    from nnwarp.sim.linear import LinearSimulator

    lin = LinearSimulator(mesh, anchors)
    seen = []
    solve = lin.factor.solve
    lin.factor.solve = lambda b: (seen.append(blas_threads()), solve(b))[1]
    with threadpool_limits(limits=2, user_api="blas"):
        lin.step(lin.init_state(), f)
        assert blas_threads() == before
    assert seen and all(n == [1] * len(n) for n in seen)


def test_frames_are_compressed_at_the_fast_zlib_level_and_read_back(tmp_path: Path) -> None:
    """meshio's default zlib level took 205 ms a dragon frame; the writer compresses at
    `VTU_ZLIB_LEVEL` during its own writes only, and the frames read back exactly."""
    import zlib

    import meshio
    import meshio.vtu._vtu as meshio_vtu

    from nnwarp.sim.recording import VTU_ZLIB_LEVEL

    mesh = box_beam(resolution=(6, 2, 2))
    seen = []
    compress = zlib.compress

    def spy(data, level=-1):  # noqa: ANN001
        seen.append(level)
        return compress(data, level)

    zlib.compress = spy  # what the writer's level-fixed compress calls
    try:
        u = np.random.default_rng(0).normal(size=(mesh.n_nodes, 3))
        vtu = FrameWriter(mesh, tmp_path).write(0.0, u, residual=np.arange(mesh.n_nodes))
    finally:
        zlib.compress = compress
    assert seen and set(seen) == {VTU_ZLIB_LEVEL}
    assert meshio_vtu.zlib is zlib  # put back after the write
    back = meshio.read(vtu)
    np.testing.assert_array_equal(back.point_data["displacement"], u)
    np.testing.assert_array_equal(back.points, mesh.X + u)
    np.testing.assert_array_equal(back.cells_dict["tetra"], mesh.tets)


@pytest.mark.parametrize("case", ["plain", "velocity nan", "too far"])
def test_the_compiled_frame_check_answers_as_numpys(case: str, monkeypatch) -> None:  # noqa: ANN001
    """`BlowUpGuard.check`'s one compiled pass gives numpy's energy budget and kinetic
    energy, and the same errors naming the same node."""
    import nnwarp.sim.run as run_module
    from nnwarp.sim.run import BlowUpGuard

    if run_module._frame_sums_compiled is None:
        pytest.skip("numba is not installed")
    mesh = box_beam(size=(2.0, 0.5, 0.5), resolution=(4, 1, 1))
    sim = LinearSimulator(mesh, anchors_where(mesh, lambda X: X[:, 0] < 1e-9), young=1e3)
    rng = np.random.default_rng(7)
    n = mesh.n_nodes
    before = State(0.01 * rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), np.zeros((n, 3)))
    u, v = before.u + 0.01 * rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    f = rng.normal(size=(n, 3))
    if case == "velocity nan":
        v[4, 2] = np.nan
    elif case == "too far":
        u[6] = [100.0, 0.0, 0.0]
    new = State(u, v, np.zeros((n, 3)), 0.01)

    kernel, calls = run_module._frame_sums_compiled, []

    def counted(*args):  # noqa: ANN002, ANN202
        calls.append(1)
        return kernel(*args)

    def check(compiled: bool) -> tuple:
        monkeypatch.setattr(run_module, "_frame_sums_compiled", counted if compiled else None)
        guard = BlowUpGuard(sim, before, energy_growth=None)
        try:
            ke = guard.check(3, before, f, new)
        except SimulationError as exc:
            return ("error", str(exc))
        return ke, guard.budget

    fast, slow = check(True), check(False)
    assert calls == [1]  # the compiled pass ran once, the numpy checks the second time
    if case == "plain":
        assert fast[0] == pytest.approx(slow[0], rel=1e-12) and fast[0] > 0
        assert fast[1] == pytest.approx(slow[1], rel=1e-12) and fast[1] > 0
    else:
        assert fast == slow
        named = "velocity of node 4" if case == "velocity nan" else "displacement of node 6"
        assert named in fast[1]


def test_nnwarps_static_pose_holds_itself_to_one_blas_thread(authors_beam) -> None:  # noqa: ANN001
    """The static pose's fixed point, its error estimate and its refinement run their
    solves on one BLAS thread, as full FEM's static solve does: between compiled passes
    two OpenBLAS threads made the authors' dragon's fixed point take 2.2-3.8 s instead of
    0.75 s (docs/results.md); the limit is set back afterwards."""
    from threadpoolctl import threadpool_info, threadpool_limits

    from nnwarp.fem.loads import Gravity
    from nnwarp.nn.nets import load_shipped_net
    from nnwarp.sim.nnwarp import NNWarpSimulator

    def blas_threads() -> list[int]:
        return [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]

    mesh, anchors = authors_beam
    f = Gravity().nodal_forces(mesh.X, mesh.node_volumes)
    sim = NNWarpSimulator(mesh, anchors, load_shipped_net("neo-hookean"), young=500.0)
    seen: list[list[int]] = []
    plain = sim.linear.static_solve

    def spy(forces: np.ndarray) -> np.ndarray:
        seen.append(blas_threads())
        return plain(forces)

    sim.linear.static_solve = spy
    with threadpool_limits(limits=2, user_api="blas"):
        before = blas_threads()
        if not before or max(before) < 2:
            pytest.skip("this BLAS cannot run two threads here")
        u, a, info = sim.quasi_static(f, refine=2)
        assert info["iterations"] > 2 and "refine" in info
        n_fixed_point = len(seen)
        estimate = sim.static_error_estimate(u, f, refined=True)
        assert blas_threads() == before
    assert n_fixed_point > 2 and all(n == [1] * len(n) for n in seen)
    assert np.isfinite(estimate) and np.abs(u).max() > np.abs(a).max() * 0.5


@pytest.mark.parametrize("method", ["full", "linear", "nnwarp"])
def test_a_newmark_run_starts_with_its_consistent_acceleration(soft_beam, method) -> None:
    """A run from rest under Newmark started with a0 = 0 under a load applied at t = 0,
    an error its trapezoidal rule never damps (full FEM's beam under gravity: 1.6 % off
    the consistent start at 0.5 s, first order in dt); `evaluate.trajectory` alone
    started consistently. Now every run does; implicit Euler's start is unchanged."""
    from nnwarp.sim.integrators import ImplicitEuler, Newmark
    from nnwarp.sim.registry import build
    from nnwarp.sim.setup import Body, Setup, Stepping

    mesh, anchors, _, f = soft_beam
    for integrator, consistent in (("newmark", True), ("implicit-euler", False)):
        setup = Setup(Body(mesh, anchors, young=300.0), Stepping(integrator, 0.02))
        sim = build(method, setup)
        assert isinstance(sim.linear.integrator if hasattr(sim, "linear") else sim.integrator,
                          Newmark if consistent else ImplicitEuler)  # fmt: skip
        run = run_simulation(sim, f, 3)
        start = sim.init_state()
        if consistent:
            start = sim.with_consistent_acceleration(start, f)
            assert np.abs(start.acc).max() > 1.0  # gravity's, not 0
        by_hand = start
        for _ in range(3):
            by_hand = sim.step(by_hand, f)
        np.testing.assert_allclose(run.state.u, by_hand.u, rtol=1e-10, atol=1e-12)
    sim = build(method, Setup(Body(mesh, anchors, young=300.0), Stepping("newmark", 0.02)))
    plain = sim.init_state()  # the old start, a0 = 0, is another trajectory under Newmark
    for _ in range(3):
        plain = sim.step(plain, f)
    new = run_simulation(sim, f, 3).state
    assert np.linalg.norm(new.u - plain.u) > 1e-3 * np.linalg.norm(new.u)


@pytest.mark.parametrize("method", ["linear", "full"])
def test_a_motion_with_no_load_runs_and_a_blow_up_under_it_is_caught(method):
    """A beam end turned 90 degrees with no load had an energy budget of 0 (the motion's
    work through its reactions is not counted) and was stopped at frame 0 as unstable.
    The body dragged at the motion's speed now stands for that work, and a step whose
    kinetic energy runs away is still caught."""
    from nnwarp.mesh.load import load_mesh
    from nnwarp.sim.prescribed import Motion, Prescribed
    from nnwarp.sim.registry import build
    from nnwarp.sim.setup import Body, Setup, Stepping

    mesh, anchors = load_mesh("beam", None, (12, 2, 2))
    end = anchors_where(mesh, "x < -2.999")
    turn = Motion(axis=(1, 0, 0), angle=np.pi / 2, center=(-3, 0, 0), ramp=1.0)
    body = Body(mesh, anchors, young=5e3, prescribed=(Prescribed(end, turn),))
    setup = Setup(body, Stepping(rayleigh=(4.0, 0.01)), loads=(Gravity((0.0, 0.0, 0.0)),))
    sim = build(method, setup)
    r = run_simulation(sim, setup.forces(), 20)
    assert r.energy_budget == 0.0 and r.kinetic_energy[-1] > 1e-3
    real = sim.step

    def runaway(state, forces):  # a step that blows up at frame 10
        new = real(state, forces)
        if new.time > 0.105:
            new = State(new.u, 1e4 * new.v, new.acc, new.time, new.aux)
        return new

    sim.step = runaway
    with pytest.raises(SimulationError, match="prescribed motion's speed"):
        run_simulation(sim, setup.forces(), 20)


@pytest.mark.parametrize("ramp", [0.0, 0.01])
def test_a_motion_done_within_the_first_step_is_not_taken_for_a_blow_up(ramp):
    """A pull with ``ramp = 0`` (the documented default: the first step) or a ramp no
    longer than dt has zero rates at every step's end, so the dragged body added nothing
    and the first frame (kinetic energy 96 against a budget of 0) was stopped as
    unstable. The speed is now also the step's own increment over dt."""
    from nnwarp.mesh.load import load_mesh
    from nnwarp.sim.prescribed import Motion, Prescribed
    from nnwarp.sim.registry import build
    from nnwarp.sim.setup import Body, Setup, Stepping

    mesh, anchors = load_mesh("beam", None, (6, 2, 2))
    end = anchors_where(mesh, "x < -2.999")
    pull = Motion(translation=(-0.3, 0.0, 0.0), ramp=ramp)
    body = Body(mesh, anchors, young=5e3, prescribed=(Prescribed(end, pull),))
    setup = Setup(body, Stepping(dt=0.01), loads=(Gravity((0.0, 0.0, 0.0)),))
    r = run_simulation(build("linear", setup), setup.forces(), 10)
    assert r.kinetic_energy[0] > 1.0  # the pull's real kinetic energy, and the run goes on
    assert len(r.kinetic_energy) == 10
    assert np.allclose(r.state.u[end, 0], -0.3)
