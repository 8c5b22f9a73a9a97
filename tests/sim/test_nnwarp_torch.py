"""The torch NNWarp step (CPU here, CUDA where a GPU is visible) against the numpy step."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("cholespy")

from nnwarp.cli import main  # noqa: E402
from nnwarp.errors import ParameterError  # noqa: E402
from nnwarp.fem.loads import DirectionalField, Gravity  # noqa: E402
from nnwarp.mesh.anchors import anchors_where  # noqa: E402
from nnwarp.mesh.generate import box_beam  # noqa: E402
from nnwarp.nn.features import node_features  # noqa: E402
from nnwarp.nn.mlp import MLP  # noqa: E402
from nnwarp.nn.nets import load_shipped_net  # noqa: E402
from nnwarp.nn.rotation import rotate_by_curl  # noqa: E402
from nnwarp.sim.baselines import modal_warp  # noqa: E402
from nnwarp.sim.integrators import ImplicitEuler, Newmark  # noqa: E402
from nnwarp.sim.linear import LinearSimulator  # noqa: E402
from nnwarp.sim.nnwarp import NNWarpSimulator  # noqa: E402
from nnwarp.sim.nnwarp_torch import (  # noqa: E402
    PHASES,
    TorchMLP,
    TorchNNWarpSimulator,
    modal_warp_torch,
    node_features_torch,
    resolve_device,
    rotate_by_curl_torch,
)

CPU = torch.device("cpu")
HAS_CUDA = torch.cuda.is_available()
needs_cuda = pytest.mark.skipif(
    not HAS_CUDA, reason="no CUDA device visible (torch.cuda.is_available() is False)"
)
KW = dict(young=1e4, poisson=0.3, integrator=ImplicitEuler(0.01), rayleigh=(0.5, 0.01))


@pytest.fixture(scope="module")
def beam():
    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(12, 2, 2))
    return mesh, anchors_where(mesh, "x > 2.9")


@pytest.fixture(scope="module")
def net():
    return load_shipped_net("neo-hookean")


def t64(x: np.ndarray, device=CPU):
    return torch.as_tensor(np.asarray(x, dtype=np.float64), device=device)


def gravity_forces(sim, scale: float) -> np.ndarray:
    return scale * Gravity(density=1.0).nodal_forces(sim.mesh.X, sim.linear.body.node_volume)


def compare_runs(mesh, anchors, net, device, steps: int, scale: float, **kw) -> dict:
    """Step the numpy and the torch simulators side by side; largest differences."""
    ref = NNWarpSimulator(mesh, anchors, net, **kw)
    dev = TorchNNWarpSimulator(NNWarpSimulator(mesh, anchors, net, **kw), device)
    f = gravity_forces(ref, scale)
    a, b = ref.init_state(), dev.init_state()
    worst = {"u": 0.0, "v": 0.0, "u_linear": 0.0, "v_linear": 0.0, "acc_linear": 0.0}
    outside = []
    for _ in range(steps):
        a, b = ref.step(a, f), dev.step(b, f)
        for key in ("u", "v"):
            ref_x, x = getattr(a, key), getattr(b, key)
            worst[key] = max(worst[key], np.abs(x - ref_x).max() / np.abs(ref_x).max())
        for key in ("u_linear", "v_linear", "acc_linear"):
            ref_x, x = a.aux[key], b.aux[key]
            worst[key] = max(worst[key], np.abs(x - ref_x).max() / np.abs(ref_x).max())
        assert b.time == pytest.approx(a.time)
        outside.append((ref.extrapolated, dev.extrapolated))
    worst["size"] = float(np.abs(a.u).max())
    worst["outside"] = outside
    worst["stats"] = (ref.guard_stats, dev.guard_stats)
    return worst


def test_torch_step_on_cpu_equals_numpy_step(beam, net):
    mesh, anchors = beam
    r = compare_runs(mesh, anchors, net, "cpu", steps=8, scale=20.0, **KW)
    assert r["size"] > 0.5  # large, rotating deformation, not a near-rest check
    for key in ("u", "v", "u_linear", "v_linear", "acc_linear"):
        assert r[key] < 1e-10, (key, r[key])
    # The clamped (outside-coverage) path was taken, and counted identically.
    assert any(n > 0 for n, _ in r["outside"])
    assert all(n == m for n, m in r["outside"])
    assert r["stats"][0]["per_frame"] == r["stats"][1]["per_frame"]


def test_newmark_consistent_mass_and_fallback_match_numpy(beam, net):
    mesh, anchors = beam
    kw = dict(
        KW,
        integrator=Newmark(0.01),
        rayleigh=(0.0, 0.02),
        lumped_mass=False,
        on_extrapolation="fallback",
    )
    r = compare_runs(mesh, anchors, net, "cpu", steps=6, scale=20.0, **kw)
    assert any(n > 0 for n, _ in r["outside"])  # the modal-warping fallback ran
    for key in ("u", "u_linear", "v_linear", "acc_linear"):
        assert r[key] < 1e-10, (key, r[key])


def test_state_from_elsewhere_is_uploaded(beam, net):
    mesh, anchors = beam
    ref = NNWarpSimulator(mesh, anchors, net, **KW)
    dev = TorchNNWarpSimulator(NNWarpSimulator(mesh, anchors, net, **KW), "cpu")
    f = gravity_forces(ref, 10.0)
    s = ref.init_state()
    for _ in range(3):
        s = ref.step(s, f)
    # A numpy state (not the one the torch sim returned last) continues the same run.
    a, b = ref.step(s, f), dev.step(s, f)
    np.testing.assert_allclose(b.u, a.u, rtol=0, atol=1e-10 * np.abs(a.u).max())
    np.testing.assert_allclose(b.v, a.v, rtol=0, atol=1e-10 * np.abs(a.v).max())
    assert np.abs(a.u - s.u).max() > 1e-3


def test_set_field_changes_the_features(beam, net):
    mesh, anchors = beam
    ref = NNWarpSimulator(mesh, anchors, net, **KW)
    dev = TorchNNWarpSimulator(NNWarpSimulator(mesh, anchors, net, **KW), "cpu")
    field = DirectionalField((1.0, 1.0, 0.0), 1.0)
    ref.set_field(field)
    dev.set_field(field)
    a = LinearSimulator(mesh, anchors, **KW).static_solve(gravity_forces(ref, 5.0))
    u_ref, u = ref.warp(a), dev.warp(a)
    np.testing.assert_allclose(u, u_ref, rtol=0, atol=1e-12 * np.abs(u_ref).max())
    assert np.abs(u_ref - NNWarpSimulator(mesh, anchors, net, **KW).warp(a)).max() > 1e-6


def test_profile_times_every_phase_and_steps(beam, net):
    mesh, anchors = beam
    dev = TorchNNWarpSimulator.create(mesh, anchors, net, "cpu", **KW)
    s0 = dev.init_state()
    f = gravity_forces(dev, 1.0)
    s1, seconds = dev.profile(s0, f)
    assert tuple(seconds) == PHASES
    assert all(t >= 0.0 for t in seconds.values())
    s2 = dev.step(s0, f)
    np.testing.assert_array_equal(s1.u, s2.u)
    assert dev.steps == 1 and dev.timings["step"] > 0.0


def random_pairs(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(a, w) with every degenerate case of the alignment among random rows."""
    a = rng.normal(size=(40, 3))
    w = rng.normal(size=(40, 3)) * 0.3
    a[0], w[0] = 0.0, 0.0  # nothing: Q = I
    a[1] = 0.0  # w's direction replaces a's
    w[2] = 0.7 * a[2]  # w parallel to a: minimal rotation
    a[3], w[3] = (0.0, -2.0, 0.0), 0.0  # antiparallel to +y
    a[4], w[4] = (0.0, 1.5, 0.0), (0.0, 0.2, 0.0)  # already on +y
    a[5] *= 1e-14  # below the zero tolerance
    w[6] = 0.0
    a[7], w[7] = (3.0, 0.0, 0.0), (-1.0, 0.0, 0.0)  # antiparallel pair
    return a, w


def test_features_equal_numpy_features(beam, net):
    mesh, anchors = beam
    sim = NNWarpSimulator(mesh, anchors, net, **KW)
    static = sim.static
    rng = np.random.default_rng(3)
    a, w = random_pairs(rng)
    n = mesh.n_nodes
    a = np.vstack([a, rng.normal(size=(n - len(a), 3))])
    w = np.vstack([w, rng.normal(size=(n - len(w), 3))])
    x_ref, Q_ref = node_features(a, w, static)
    x, Q = node_features_torch(t64(a), t64(w), t64(static.as_array()))
    np.testing.assert_allclose(x.numpy(), x_ref, rtol=0, atol=1e-13)
    np.testing.assert_allclose(Q.numpy(), Q_ref, rtol=0, atol=1e-13)
    # Q is the aligned frame: Q a = (0, |a|, 0) on the regular rows.
    Qa = np.einsum("nij,nj->ni", Q.numpy(), a)[8:]
    np.testing.assert_allclose(Qa[:, 1], np.linalg.norm(a[8:], axis=1), rtol=1e-12)
    assert np.abs(Qa[:, [0, 2]]).max() < 1e-12


def test_rotation_and_modal_warp_equal_numpy():
    rng = np.random.default_rng(5)
    w = rng.normal(size=(50, 3))
    w[:10] *= 1e-6  # the Taylor branches
    w[10] = 0.0
    f = rng.normal(size=(50, 3))
    for transpose in (False, True):
        ref = rotate_by_curl(w, f, transpose=transpose)
        got = rotate_by_curl_torch(t64(w), t64(f), transpose=transpose).numpy()
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(
        modal_warp_torch(t64(w), t64(f)).numpy(), modal_warp(w, f), rtol=0, atol=1e-14
    )


def relu_net(seed: int) -> MLP:
    rng = np.random.default_rng(seed)
    sizes = (7, 12, 9, 3)
    return MLP(
        weights=tuple(rng.normal(size=(o, i)) for i, o in zip(sizes[:-1], sizes[1:], strict=True)),
        biases=tuple(rng.normal(size=o) for o in sizes[1:]),
        x_mean=rng.normal(size=7),
        x_std=rng.uniform(0.5, 2.0, size=7),
        y_mean=rng.normal(size=3),
        y_std=rng.uniform(0.1, 1.0, size=3),
        activation="relu",
    )


def test_mlp_in_torch_equals_numpy(net):
    rng = np.random.default_rng(7)
    x = rng.uniform(-1.0, 1.0, size=(3000, 7))
    for m in (net, relu_net(1)):
        ref = m(x)
        got = TorchMLP(m, CPU)(t64(x)).numpy()
        assert np.abs(got - ref).max() < 1e-12 * max(1.0, np.abs(ref).max())
        assert np.abs(ref).max() > 1e-3
    got32 = TorchMLP(net, CPU, torch.float32)(t64(x)).numpy()
    ref32 = net(x, dtype=np.float32)
    assert got32.dtype == np.float32
    assert np.abs(got32 - ref32).max() < 1e-5 * np.abs(ref32).max()


@pytest.mark.skipif(HAS_CUDA, reason="a CUDA device is visible")
def test_cuda_without_a_gpu_raises_a_clear_error(beam, net):
    mesh, anchors = beam
    with pytest.raises(ParameterError, match="no CUDA device is visible"):
        resolve_device("cuda")
    with pytest.raises(ParameterError, match="no CUDA device is visible"):
        TorchNNWarpSimulator(NNWarpSimulator(mesh, anchors, net, **KW), "cuda")


def test_bad_device_and_simulator_are_refused(beam):
    mesh, anchors = beam
    with pytest.raises(ParameterError, match="device='tpu'"):
        resolve_device("tpu")
    with pytest.raises(ParameterError, match="must be an NNWarpSimulator"):
        TorchNNWarpSimulator(LinearSimulator(mesh, anchors), "cpu")


def test_simulate_command_runs_the_torch_step(tmp_path, capsys):
    import meshio

    args = ["simulate", "--mesh", "beam", "--frames", "2", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "np")]) == 0
    assert main([*args, "--out", str(tmp_path / "t"), "--device", "cpu"]) == 0
    ref = meshio.read(tmp_path / "np" / "frame_00001.vtu").point_data["displacement"]
    got = meshio.read(tmp_path / "t" / "frame_00001.vtu").point_data["displacement"]
    assert np.abs(ref).max() > 1e-4
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-10 * np.abs(ref).max())
    capsys.readouterr()
    assert main([*args, "--out", str(tmp_path / "l"), "--method", "linear", "--device", "cpu"])
    assert "runs NNWarp's step only" in capsys.readouterr().err
    if not HAS_CUDA:
        assert main([*args, "--out", str(tmp_path / "c"), "--device", "cuda"]) == 2
        assert "no CUDA device is visible" in capsys.readouterr().err


@needs_cuda
def test_torch_step_on_cuda_equals_numpy_step(beam, net):
    mesh, anchors = beam
    r = compare_runs(mesh, anchors, net, "cuda", steps=8, scale=20.0, **KW)
    for key in ("u", "v", "u_linear", "v_linear", "acc_linear"):
        assert r[key] < 1e-10, (key, r[key])
    assert all(n == m for n, m in r["outside"])


@needs_cuda
def test_features_and_mlp_on_cuda_equal_numpy(beam, net):
    mesh, anchors = beam
    static = NNWarpSimulator(mesh, anchors, net, **KW).static
    rng = np.random.default_rng(11)
    a, w = rng.normal(size=(mesh.n_nodes, 3)), rng.normal(size=(mesh.n_nodes, 3))
    cuda = torch.device("cuda")
    x, Q = node_features_torch(t64(a, cuda), t64(w, cuda), t64(static.as_array(), cuda))
    x_ref, Q_ref = node_features(a, w, static)
    np.testing.assert_allclose(x.cpu().numpy(), x_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Q.cpu().numpy(), Q_ref, rtol=0, atol=1e-12)
    y = TorchMLP(net, cuda)(x).cpu().numpy()
    np.testing.assert_allclose(y, net(x_ref), rtol=0, atol=1e-12)


def test_without_torch_the_numpy_path_runs_and_device_says_why(tmp_path):
    import subprocess
    import sys

    code = (
        "import sys; sys.modules['torch'] = None\n"  # as if torch were not installed
        "from nnwarp.cli import main\n"
        f"out = {str(tmp_path)!r}\n"
        "args = ['simulate', '--mesh', 'beam', '--frames', '1', '--quiet', '--out']\n"
        "assert main(args + [out + '/np']) == 0\n"
        "assert main(args + [out + '/t', '--device', 'cpu']) == 2\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "needs torch, which is not installed" in proc.stderr
    assert (tmp_path / "np" / "frame_00000.vtu").is_file()


def test_a_field_set_on_the_wrapped_simulator_reaches_the_torch_step(beam, net):
    """The static features live in the wrapped simulator; a set_field made there (not
    through the wrapper) left the torch copy's old ones (2.5 % off after a few steps)."""
    mesh, anchors = beam
    ref = NNWarpSimulator(mesh, anchors, net, **KW)
    dev = TorchNNWarpSimulator(NNWarpSimulator(mesh, anchors, net, **KW), "cpu")
    field = DirectionalField((1.0, 1.0, 0.0), 1.0)
    ref.set_field(field)
    dev.sim.set_field(field)
    f = gravity_forces(ref, 10.0)
    a, b = ref.init_state(), dev.init_state()
    for _ in range(3):
        a, b = ref.step(a, f), dev.step(b, f)
    np.testing.assert_allclose(b.u, a.u, rtol=0, atol=1e-10 * np.abs(a.u).max())
