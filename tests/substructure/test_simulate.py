"""Substructured NNWarp: one domain is plain NNWarp, rigid parents carry children rigidly,
added mass is the carried kinetic energy, and a cut beam matches the whole beam."""

import numpy as np
import pytest

from conftest import random_net
from nnwarp.errors import ParameterError
from nnwarp.fem.loads import Gravity
from nnwarp.mesh.anchors import anchors_where
from nnwarp.mesh.generate import box_beam
from nnwarp.nn.nets import load_shipped_net
from nnwarp.nn.rotation import rotations_from_curl
from nnwarp.sim.integrators import ImplicitEuler
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.substructure.domains import Domains
from nnwarp.substructure.simulate import SubstructuredSimulator

KW = dict(young=5e4, poisson=0.3, density=1.0, integrator=ImplicitEuler(0.01), rayleigh=(4, 0.01))


def _cut_beam(n_domains: int, resolution=(12, 2, 2)):
    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=resolution)
    anchors = anchors_where(mesh, "x < -2.9")
    cx = mesh.X[mesh.tets].mean(axis=1)[:, 0]
    labels = np.minimum(((cx + 3.0) / 6.0 * n_domains).astype(int), n_domains - 1)
    return mesh, anchors, Domains.from_labels(mesh, labels, anchors)


def _gravity(mesh):
    return Gravity().nodal_forces(mesh.X, mesh.node_volumes)


def test_one_domain_is_plain_nnwarp():
    mesh, anchors, dom = _cut_beam(1)
    net = load_shipped_net("neo-hookean")
    sub = SubstructuredSimulator(mesh, anchors, dom, net, **{**KW, "young": 5e3})
    ref = NNWarpSimulator(mesh, anchors, net, **{**KW, "young": 5e3})
    f = _gravity(mesh)
    a, b = ref.init_state(), sub.init_state()
    for _ in range(10):
        a, b = ref.step(a, f), sub.step(b, f)
    assert np.abs(a.u).max() > 0.03
    assert np.allclose(b.u, a.u, rtol=0, atol=1e-12)


def test_children_follow_a_rigidly_moving_root():
    mesh, anchors, dom = _cut_beam(3)
    sub = SubstructuredSimulator(mesh, anchors, dom, random_net(0, zero_output=True), **KW)
    R = rotations_from_curl(np.array([[0.3, -0.5, 0.2]]))[0]
    t = np.array([0.2, -0.1, 0.4])
    st = sub.stacked
    u_local = np.zeros((st.mesh.n_nodes, 3))
    root = st.copies[dom.root]
    u_local[root] = st.mesh.X[root] @ R.T + t - st.mesh.X[root]
    u, x, (rotation, _) = sub.place(u_local)
    assert np.allclose(u, mesh.X @ R.T + t - mesh.X, atol=1e-12)
    for k in dom.order[1:]:
        assert np.allclose(rotation[k], R, atol=1e-12)
    assert np.allclose(x, st.mesh.X @ R.T + t, atol=1e-12)


def test_rest_stays_at_rest():
    mesh, anchors, dom = _cut_beam(3)
    sub = SubstructuredSimulator(mesh, anchors, dom, load_shipped_net("neo-hookean"), **KW)
    s = sub.init_state()
    for _ in range(3):
        s = sub.step(s, np.zeros_like(mesh.X))
    assert np.abs(s.u).max() < 1e-14
    assert np.abs(s.aux["frame_omega"]).max() < 1e-9
    assert np.abs(s.aux["frame_acceleration"]).max() < 1e-9


def test_added_mass_is_the_kinetic_energy_of_the_carried_subtree():
    mesh, anchors, dom = _cut_beam(3)
    sub = SubstructuredSimulator(mesh, anchors, dom, random_net(0, zero_output=True), **KW)
    k = int(dom.order[1])
    block = sub.added_mass(k)
    st = sub.stacked
    origin = sub.rest_origin[k]
    rng = np.random.default_rng(0)
    vt, wt = rng.normal(size=3), rng.normal(size=3)
    # Interface nodes move rigidly with velocity vt + wt x r: the carried subtree too.
    j = st.parent_copies[k]
    v_iface = vt + np.cross(wt, st.mesh.X[j] - origin)
    c = sub.subtree[k]
    v_sub = vt + np.cross(wt, st.mesh.X[c] - origin)
    expected = 0.5 * np.sum(sub.mass[c] * np.sum(v_sub**2, axis=1))
    assert 0.5 * v_iface.ravel() @ block @ v_iface.ravel() == pytest.approx(expected, rel=1e-10)


@pytest.mark.parametrize("n_domains", [2, 3])
def test_cut_beam_matches_the_whole_beam(n_domains):
    """A force-rotated linear beam (zero net) cut in domains, against the same uncut, under
    gravity after the transient: the cut clamps interfaces rigidly in the child frames
    (measured 1.8% and 3.6% here, sagging 4% of the length)."""
    mesh, anchors, dom = _cut_beam(n_domains)
    net = random_net(0, zero_output=True)
    sub = SubstructuredSimulator(mesh, anchors, dom, net, **KW)
    ref = NNWarpSimulator(mesh, anchors, net, **KW)
    f = _gravity(mesh)
    a, b = ref.init_state(), sub.init_state()
    for _ in range(120):
        a, b = ref.step(a, f), sub.step(b, f)
    err = np.linalg.norm(b.u - a.u) / np.linalg.norm(a.u)
    assert np.abs(a.u[:, 1]).max() > 0.2
    assert err < 0.05
    # Without the interface forces, the root would not carry the children.
    free = SubstructuredSimulator(mesh, anchors, dom, net, **KW)
    s = free.init_state()
    for _ in range(120):
        aux = dict(s.aux)
        aux["interface_forces"] = np.zeros_like(aux["interface_forces"])
        s = free.step(type(s)(s.u, s.v, s.acc, s.time, aux), f)
    assert np.linalg.norm(s.u - a.u) / np.linalg.norm(a.u) > 4 * err


def test_bad_arguments_are_named():
    mesh, anchors, dom = _cut_beam(2)
    net = random_net(0, zero_output=True)
    with pytest.raises(ParameterError, match="reaction_inertia"):
        SubstructuredSimulator(mesh, anchors, dom, net, reaction_inertia="full", **KW)
    other = box_beam(size=(6.0, 1.0, 1.0), resolution=(6, 2, 2))
    with pytest.raises(ParameterError, match="labels"):
        SubstructuredSimulator(other, anchors_where(other, "x < -2.9"), dom, net, **KW)
    sub = SubstructuredSimulator(mesh, anchors, dom, net, **KW)
    with pytest.raises(ParameterError, match="start from"):
        sub.step(NNWarpSimulator(mesh, anchors, net, **KW).init_state(), _gravity(mesh))


def test_scene_with_generator_domains_runs_substructured(tmp_path):
    from nnwarp.cli import main
    from nnwarp.scene import Scene, build_simulator

    text = """
[mesh]
generator = "T"
resolution = [12, 2, 2]
domains = "generator"

[method]
name = "nnwarp"

[[forces]]
type = "gravity"

[output]
folder = "run"
frames = 3
"""
    (tmp_path / "t.toml").write_text(text)
    setup = build_simulator(Scene.from_toml(tmp_path / "t.toml"))
    assert isinstance(setup.simulator, SubstructuredSimulator)
    assert setup.simulator.domains.n_domains == 3
    assert main(["simulate", str(tmp_path / "t.toml"), "--quiet"]) == 0
    assert (tmp_path / "run" / "frame.pvd").is_file()
    # The same scene with the domains split over two processes.
    args = ["simulate", str(tmp_path / "t.toml"), "--quiet", "--workers", "2", "--out"]
    assert main([*args, str(tmp_path / "run2")]) == 0
    assert (tmp_path / "run2" / "frame.pvd").is_file()
    for bad_workers, match in (("workers = 3", "workers must be 1 or 2"),):
        (tmp_path / "w.toml").write_text(text.replace('domains = "generator"', bad_workers))
        with pytest.raises(ParameterError, match=match):
            Scene.from_toml(tmp_path / "w.toml")
    (tmp_path / "w.toml").write_text(text.replace('domains = "generator"', "workers = 2"))
    with pytest.raises(ParameterError, match="give domains too"):
        Scene.from_toml(tmp_path / "w.toml")
    bad = text.replace('name = "nnwarp"', 'name = "linear"')
    (tmp_path / "bad.toml").write_text(bad)
    with pytest.raises(ParameterError, match=r"bad\.toml: \[mesh\] domains: substructuring runs"):
        build_simulator(Scene.from_toml(tmp_path / "bad.toml"))  # names the scene file


def test_a_runaway_frame_stops_with_a_simulation_error():
    from nnwarp.errors import SimulationError
    from nnwarp.sim.frames import FrameMotion

    mesh, anchors, dom = _cut_beam(2)
    sub = SubstructuredSimulator(mesh, anchors, dom, random_net(0, zero_output=True), **KW)
    motion = FrameMotion.at_rest(sub.rest_origin)
    sub._check_frames(motion, 0.01)
    spun = FrameMotion(
        motion.rotation,
        motion.origin,
        motion.velocity,
        motion.acceleration,
        np.array([[0.0, 0.0, 0.0], [0.0, 80.0, 0.0]]),
        motion.alpha,
    )
    with pytest.raises(SimulationError, match="frame of domain 1 turned by 0.8 rad"):
        sub._check_frames(spun, 0.01)


def test_all_modes_reduced_equals_the_full_stacked_step():
    mesh, anchors, dom = _cut_beam(2, resolution=(6, 1, 1))
    net = load_shipped_net("neo-hookean")
    kw = {**KW, "young": 5e3}
    full = SubstructuredSimulator(mesh, anchors, dom, net, **kw)
    n_free = full.inner.linear.assembler.n_free
    reduced = SubstructuredSimulator(mesh, anchors, dom, net, modes=n_free, **kw)
    f = _gravity(mesh)
    a, b = full.init_state(), reduced.init_state()
    for _ in range(8):
        a, b = full.step(a, f), reduced.step(b, f)
    assert np.abs(a.u).max() > 0.01
    assert np.allclose(b.u, a.u, rtol=0, atol=1e-8 * np.abs(a.u).max())


def _branching_beam():
    """A beam held in the middle and cut in five slabs: the root in the middle, two
    children, two grandchildren (levels of two frames each)."""
    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(15, 2, 2))
    anchors = anchors_where(mesh, lambda X: np.abs(X[:, 0]) < 0.3)
    cx = mesh.X[mesh.tets].mean(axis=1)[:, 0]
    labels = np.minimum(((cx + 3.0) / 6.0 * 5).astype(int), 4)
    return mesh, anchors, Domains.from_labels(mesh, labels, anchors)


def _moving_state(sub, seed=0):
    """A state with random domain motion, frames and interface forces."""
    from nnwarp.sim.frames import FrameMotion

    rng = np.random.default_rng(seed)
    s = sub.init_state()
    N, d = sub.stacked.mesh.n_nodes, sub.domains.n_domains
    R = rotations_from_curl(rng.normal(scale=0.5, size=(d, 3)))
    R[sub.domains.root] = np.eye(3)
    motion = FrameMotion(R, *(rng.normal(size=(d, 3)) for _ in range(5)))
    aux = {
        **s.aux,
        **motion.as_arrays(),
        "domain_u": rng.normal(scale=0.1, size=(N, 3)),
        "domain_v": rng.normal(size=(N, 3)),
        "interface_forces": rng.normal(size=(N, 3)),
    }
    return type(s)(s.u, s.v, s.acc, s.time, aux), motion, rng


@pytest.mark.parametrize("compiled", [False, True])
def test_batched_phases_equal_a_direct_per_domain_evaluation(compiled):
    """`local_forces`, `place` and `interface_forces` treat all domains' nodes at once
    (compiled or numpy): against the per-domain formulas, with random frames."""
    from nnwarp.sim.frames import inertial_forces
    from nnwarp.substructure import step_kernels

    if compiled and not step_kernels.available():
        pytest.skip("numba is not installed")
    mesh, anchors, dom = _branching_beam()
    sub = SubstructuredSimulator(mesh, anchors, dom, random_net(0, zero_output=True), **KW)
    sub.compiled = compiled
    assert [len(level) for level in sub._levels] == [2, 2]
    st = sub.stacked
    state, motion, rng = _moving_state(sub)
    forces = rng.normal(size=mesh.X.shape)

    # Forces into the frames: R_k^T f per domain, the fictitious forces of the children
    # (the per-node branch of `inertial_forces`) and the carried masses' share.
    f_ext, f_local = sub.local_forces(state, forces)
    share = forces[st.copy_of] * sub.share[:, None]
    f_world = share + state.aux["interface_forces"]
    expected = np.empty_like(f_world)
    acc = np.zeros_like(f_world)
    for k, sl in enumerate(st.slices):
        expected[sl] = (motion.rotation[k].T @ f_world[sl].T).T
        if k != dom.root:
            n_k = sl.stop - sl.start
            acc[sl] = -inertial_forces(
                np.ones(n_k),
                sub.rest_offset[sl] + state.aux["domain_u"][sl],
                state.aux["domain_v"][sl],
                motion.rotation[k].T @ motion.acceleration[k],
                np.tile(motion.omega[k], (n_k, 1)),
                np.tile(motion.alpha[k], (n_k, 1)),
            )
    expected -= sub.mass[:, None] * acc
    expected -= (sub._carried_mass @ acc.ravel()).reshape(-1, 3)
    assert np.allclose(f_ext, share, rtol=0, atol=1e-14)
    scale = np.abs(expected).max()
    assert np.allclose(f_local, expected, rtol=0, atol=1e-12 * scale)

    # Frames root first, each fitted to where its parent put its patch.
    u_local = state.aux["domain_u"]
    u, x, (rotation, origin) = sub.place(u_local)
    x_ref = sub.rest_offset + u_local
    R_ref = np.tile(np.eye(3), (dom.n_domains, 1, 1))
    for k in dom.order[1:]:
        R_ref[k], q = sub.frame_fits[k](x_ref[sub.frame_copies[k]])
        assert np.allclose(origin[k], q, rtol=0, atol=1e-13)
        x_ref[st.slices[k]] = q + x_ref[st.slices[k]] @ R_ref[k].T
    assert np.allclose(rotation, R_ref, rtol=0, atol=1e-13)
    assert np.abs(rotation - np.eye(3)).max() > 0.1
    assert np.allclose(x, x_ref, rtol=0, atol=1e-13)
    assert np.allclose(u, x_ref[st.owner_copy] - mesh.X, rtol=0, atol=1e-13)

    # Interface forces: each child's subtree resultant as a rigid patch load.
    out = sub.interface_forces(f_ext, x)
    expected = np.zeros_like(out)
    for k in sub.children:
        c = sub.subtree[k]
        F = f_ext[c].sum(axis=0)
        j, w = st.parent_copies[k], sub.interface_weights[k]
        centroid = w @ x[j]
        tau = np.cross(x[c] - centroid, f_ext[c]).sum(axis=0)
        r = x[j] - centroid
        J = sum(wi * (ri @ ri * np.eye(3) - np.outer(ri, ri)) for wi, ri in zip(w, r, strict=True))
        omega = np.linalg.solve(J, tau)
        expected[j] += w[:, None] * (F + np.cross(omega, r))
    assert np.allclose(out, expected, rtol=0, atol=1e-12 * np.abs(expected).max())


def test_compiled_and_numpy_steps_agree():
    from nnwarp.substructure import step_kernels

    if not step_kernels.available():
        pytest.skip("numba is not installed")
    mesh, anchors, dom = _branching_beam()
    net = load_shipped_net("neo-hookean")
    a = SubstructuredSimulator(mesh, anchors, dom, net, **{**KW, "young": 5e3})
    b = SubstructuredSimulator(mesh, anchors, dom, net, **{**KW, "young": 5e3})
    b.compiled = False
    f = _gravity(mesh)
    sa, sb = a.init_state(), b.init_state()
    for _ in range(10):
        sa, sb = a.step(sa, f), b.step(sb, f)
    assert np.abs(sa.u).max() > 0.01
    assert np.allclose(sa.u, sb.u, rtol=0, atol=1e-11 * np.abs(sa.u).max())
    assert np.allclose(sa.v, sb.v, rtol=0, atol=1e-9 * np.abs(sa.v).max())


def test_the_builder_runs_the_net_and_the_factor_in_the_precisions_asked_for():
    """`build_substructured` honours `BuildOptions.net_dtype` and `solve_dtype` (it once
    ran every domain's net in float64 whatever was asked, at twice the warp's cost)."""
    from nnwarp.sim.setup import Body, Setup
    from nnwarp.sim.simulator import BuildOptions
    from nnwarp.substructure.simulate import build_substructured

    mesh, anchors, dom = _cut_beam(2)
    setup = Setup(Body(mesh, anchors))
    f = _gravity(mesh)
    poses = {}
    for dtype in ("float32", "float64"):
        options = BuildOptions(
            net=load_shipped_net("neo-hookean"), net_dtype=dtype, solve_dtype=dtype
        )
        sim = build_substructured(setup, options, dom)
        assert sim.inner.net_dtype == np.dtype(dtype).type
        assert sim.inner.linear.factor_dtype == np.dtype(dtype)
        if sim.inner.per_node is not None:
            assert sim.inner.per_node.dtype == np.dtype(dtype)
        state = sim.init_state()
        for _ in range(5):
            state = sim.step(state, f)
        poses[dtype] = state.u
    scale = np.abs(poses["float64"]).max()
    assert scale > 1e-3
    np.testing.assert_allclose(poses["float32"], poses["float64"], rtol=0, atol=1e-5 * scale)
    with pytest.raises(ParameterError, match="net_dtype"):
        build_substructured(setup, BuildOptions(net_dtype="half"), dom)


def test_a_substructured_run_holds_the_blas_to_one_thread_between_its_steps_too():
    """`run_simulation` steps a substructured simulator under one BLAS thread, a scene's
    per-frame physics check included: a BLAS call there on two threads left OpenBLAS's
    threads spinning on the core the next step's two-thread kernels needed (the authors'
    dragon with its check each frame: 16-33 ms a step against 9.5 ms)."""
    from threadpoolctl import threadpool_info, threadpool_limits

    from nnwarp.sim.run import run_simulation

    def blas_threads() -> list[int]:
        return [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]

    mesh, anchors, dom = _cut_beam(2)
    sub = SubstructuredSimulator(mesh, anchors, dom, random_net(0, zero_output=True), **KW)
    seen: list[list[int]] = []
    with threadpool_limits(limits=2, user_api="blas"):
        before = blas_threads()
        if not before or max(before) < 2:
            pytest.skip("this BLAS cannot run two threads here")
        after = lambda k, old, new, f: seen.append(blas_threads())  # noqa: E731
        run_simulation(sub, _gravity(mesh), 2, after_step=after)
        assert blas_threads() == before
    assert len(seen) == 2 and all(n == [1] * len(n) for n in seen)
