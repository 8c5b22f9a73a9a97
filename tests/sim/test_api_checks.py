"""The simulator API refuses what it used to take silently or fail on deep inside numpy:
anchors that are not indices, a state of another mesh, a misspelt factor precision, a
refinement on a device; a net of another material is warned; init_state's arrays are
separate. The simulator classes, `build` and `run_simulation` called directly name what
is wrong with their arguments (they failed deep inside with an AttributeError or took
a huge density)."""

from __future__ import annotations

import numpy as np
import pytest

from nnwarp.errors import FactorizationError, NetFileError, ParameterError
from nnwarp.fem.loads import Gravity
from nnwarp.fem.materials import NeoHookean
from nnwarp.mesh.load import load_mesh
from nnwarp.nn.nets import load_shipped_net
from nnwarp.sim.full import FullSimulator
from nnwarp.sim.linear import LinearSimulator
from nnwarp.sim.nnwarp import NNWarpSimulator
from nnwarp.sim.refine import RefineOptions
from nnwarp.sim.registry import build
from nnwarp.sim.run import run_simulation
from nnwarp.sim.setup import Body, Setup, Stepping
from nnwarp.sim.simulator import BuildOptions
from nnwarp.solvers.supernodal import check_dtype


@pytest.fixture(scope="module")
def small():
    return load_mesh("beam", resolution=(6, 2, 2))


def test_anchors_must_be_indices(small) -> None:
    """A boolean mask of 9 anchors was cast to nodes 0 and 1; floats were truncated."""
    mesh, anchors = small
    mask = mesh.X[:, 0] > 2.9
    with pytest.raises(ParameterError, match="must be integers, got dtype bool; for a mask"):
        LinearSimulator(mesh, mask)
    with pytest.raises(ParameterError, match="must be integers, got dtype float64"):
        LinearSimulator(mesh, anchors + 0.5)
    with pytest.raises(ParameterError, match="fixed DOF"):
        LinearSimulator(mesh, anchors, fixed_dofs=np.array([0.5]))
    assert np.array_equal(LinearSimulator(mesh, np.flatnonzero(mask)).body.anchors, anchors)


@pytest.mark.parametrize("method", ["linear", "full", "corotational", "nnwarp", "modal"])
def test_a_state_of_another_mesh_is_refused(small, method: str) -> None:
    mesh, anchors = small
    other, other_anchors = load_mesh("beam", resolution=(8, 2, 2))
    setup = Setup(Body(mesh, anchors))
    state = build(method, Setup(Body(other, other_anchors))).init_state()
    with pytest.raises(ParameterError, match=r"state.u has shape \(81, 3\).*\(63, 3\)"):
        build(method, setup).step(state, setup.forces())
    with pytest.raises(ParameterError, match="state of another mesh"):
        run_simulation(build(method, setup), setup.forces(), 2, state=state)


def test_init_state_arrays_are_separate(small) -> None:
    mesh, anchors = small
    s = build("nnwarp", Setup(Body(mesh, anchors))).init_state()
    arrays = [s.u, s.v, s.acc, *s.aux.values()]
    assert len({id(a) for a in arrays}) == len(arrays) == 6
    assert not any(np.shares_memory(a, b) for i, a in enumerate(arrays) for b in arrays[i + 1 :])
    with pytest.raises(ValueError, match="read-only"):  # ignored by the step: said so
        s.u[0, 0] = 1.0
    s.aux["u_linear"][0, 0] = 0.0  # where a start elsewhere goes


def test_a_misspelt_factor_precision_is_refused(small) -> None:
    """np.dtype of a bad name failed, and None then tested equal to float64."""
    mesh, anchors = small
    with pytest.raises(FactorizationError, match="float64 or float32"):
        check_dtype("flaot32")
    with pytest.raises(ParameterError, match="factor_dtype"):
        build("linear", Setup(Body(mesh, anchors)), BuildOptions(solve_dtype="bogus"))
    assert check_dtype("float32") == np.float32


def test_refinement_on_a_device_is_refused(small) -> None:
    pytest.importorskip("torch")
    mesh, anchors = small
    with pytest.raises(ParameterError, match="refine=3 runs on the CPU only"):
        build("nnwarp", Setup(Body(mesh, anchors)), BuildOptions(device="torch-cpu", refine=3))


def test_a_net_of_another_material_is_warned(small) -> None:
    mesh, anchors = small
    net = load_shipped_net("neo-hookean")
    with pytest.warns(UserWarning, match="trained for 'neo-hookean', the body is 'stvk'"):
        build("nnwarp", Setup(Body(mesh, anchors, material="stvk")), BuildOptions(net=net))
    # the constructor says so too (only the registry's build did)
    from nnwarp.fem.materials import StVK
    from nnwarp.sim.nnwarp import NNWarpSimulator

    with pytest.warns(UserWarning, match="trained for 'neo-hookean', the body is 'stvk'"):
        NNWarpSimulator(mesh, anchors, net, material=StVK.from_young_poisson(5e3, 0.3))


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda m, a: Stepping(dt="0.01"), "dt must be a number"),
        (lambda m, a: Stepping(dt=1e-200), r"dt must be a number in \[1e-12, 1e12\]"),
        (lambda m, a: Stepping(rayleigh=(1.0,)), r"rayleigh must be \(alpha, beta\)"),
        (lambda m, a: Stepping(rayleigh=4.0), r"rayleigh must be \(alpha, beta\)"),
        (lambda m, a: Body(m, a, density="1"), "density must be a number"),
        (lambda m, a: Body(m, a, young="5e3"), "young must be a number"),
        (lambda m, a: Body("beam", a), "mesh must be a TetMesh"),
        (lambda m, a: Setup(Body(m, a), stepping=0.01), "stepping must be a Stepping"),
        (lambda m, a: Setup(m), "body must be a Body"),
        (lambda m, a: Setup(Body(m, a), loads=("gravity",)), "loads must be a tuple of force"),
    ],
)
def test_set_up_values_of_the_wrong_type_are_named(small, make, message) -> None:
    with pytest.raises(ParameterError, match=message):
        make(*small)


def test_a_bool_is_no_count(small) -> None:
    mesh, anchors = small
    sim = build("linear", Setup(Body(mesh, anchors)))
    with pytest.raises(ParameterError, match="frames must be an integer"):
        run_simulation(sim, np.zeros((mesh.n_nodes, 3)), True)
    with pytest.raises(ParameterError, match="refine iterations must be an integer"):
        RefineOptions(iterations=True)


@pytest.mark.parametrize(
    ("options", "kwargs", "message"),
    [
        ("refine", dict(rotate="no"), "refine rotate must be True or False"),  # taken as True
        ("refine", dict(tol="1e-3"), "refine tol must be a number"),  # numpy's TypeError
        ("refine", dict(history=True), "refine history must be an integer"),
        ("repair", dict(rings=True), "repair rings must be an integer"),  # taken as 1
        ("repair", dict(rtol="x"), "repair rtol must be a number"),
        ("repair", dict(j_bad=float("nan")), "repair j_bad must lie in"),
    ],
)
def test_refine_and_repair_options_name_a_value_of_the_wrong_kind(options, kwargs, message):
    from nnwarp.sim.repair import RepairOptions

    kind = RefineOptions if options == "refine" else RepairOptions
    with pytest.raises(ParameterError, match=message):
        kind(**kwargs)
    assert kind(**{k: np.int64(3) for k in ("rings", "history") if k in kind.__annotations__})


def test_a_stepped_warped_state_is_read_only(small) -> None:
    """An edit in place was stepped with the caches of the old values (13 % of a step)."""
    mesh, anchors = small
    setup = Setup(Body(mesh, anchors))
    sim = build("nnwarp", setup)
    state = sim.step(sim.init_state(), setup.forces())
    linear = [state.aux[k] for k in ("u_linear", "v_linear", "acc_linear")]
    for array in (state.u, state.v, *linear):
        with pytest.raises(ValueError, match="read-only"):
            array[0, 0] = 1.0


def test_shipped_net_names_are_spelt_freely() -> None:
    for name in ("neohookean-family", "Neo_Hookean_T", "neohookean", "corot"):
        assert load_shipped_net(name).layer_sizes[0] == 7
    with pytest.raises(NetFileError, match="named by a string"):
        load_shipped_net(None)


def test_a_state_from_the_torch_step_is_read_only(small) -> None:
    """Its device copy is what the next step uses: an edit in place was ignored."""
    pytest.importorskip("torch")
    mesh, anchors = small
    setup = Setup(Body(mesh, anchors, young=1e3))
    sim = build("nnwarp", setup, BuildOptions(device="torch-cpu"))
    state = sim.step(sim.init_state(), setup.forces())
    for array in (state.u, state.v, *(state.aux[k] for k in ("u_linear", "v_linear"))):
        with pytest.raises(ValueError, match="read-only"):
            array[0, 0] = 0.0


NH = NeoHookean.from_young_poisson(5e3, 0.3)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        # each failed inside with an AttributeError, TypeError or ValueError
        (lambda m, a: LinearSimulator((m.X, m.tets), a), r"mesh must be a TetMesh .*got tuple"),
        (lambda m, a: LinearSimulator("beam", a), r"mesh must be a TetMesh .*got str"),
        (lambda m, a: LinearSimulator(m, a, density="1"), r"density must be a number, got '1'"),
        (lambda m, a: LinearSimulator(m, a, integrator=0.01), r"integrator must be an Integr"),
        (lambda m, a: LinearSimulator(m, a, integrator="newmark"), r"integrator must be an Int"),
        (lambda m, a: LinearSimulator(m, a, rayleigh=4.0), r"rayleigh must be \(alpha, beta\)"),
        (lambda m, a: LinearSimulator(m, a, rayleigh=("a", "b")), "a Rayleigh coefficient must"),
        (lambda m, a: FullSimulator(m, a, "neo-hookean"), r"material must be a material .*'neo"),
        (lambda m, a: FullSimulator(m, a, None), r"material must be a material .*got None"),
        (lambda m, a: FullSimulator(m, a, NH, density="1"), r"density must be a number"),
        (lambda m, a: NNWarpSimulator(m, a, None), r"net must be an MLP .*got None"),
        (lambda m, a: NNWarpSimulator(m, a, "neo-hookean"), r"net must be an MLP .*'neo-hookean'"),
        (lambda m, a: build("linear", Body(m, a)), r"setup must be a Setup .*got Body"),
        (lambda m, a: build("linear", None), r"setup must be a Setup .*got None"),
        (lambda m, a: build(None, Setup(Body(m, a))), r"method name must be a string, got None"),
        (lambda m, a: build("linear", Setup(Body(m, a)), "x"), r"options must be a BuildOptions"),
        (lambda m, a: Setup(Body(m, a), loads=Gravity()), r"loads must be a tuple .*loads=\(Gr"),
    ],
)
def test_constructor_arguments_of_the_wrong_kind_are_named(small, make, message) -> None:
    with pytest.raises(ParameterError, match=message):
        make(*small)


@pytest.mark.parametrize(
    "make",
    [
        lambda m, a: Body(m, a, density=1e300),
        lambda m, a: LinearSimulator(m, a, density=1e300),
        lambda m, a: NNWarpSimulator(m, a, load_shipped_net("neo-hookean"), density=1e300),
        lambda m, a: FullSimulator(m, a, NH, density=1e300),
    ],
)
def test_a_huge_density_is_refused_by_every_constructor(small, make) -> None:
    """It was taken: gravity's forces then overflowed ("force_scale must be finite")."""
    with pytest.raises(ParameterError, match=r"density must be at most 1e\+30 kg/m\^3"):
        make(*small)


@pytest.mark.parametrize("method", ["linear", "nnwarp", "full"])
def test_step_names_a_bad_state_or_force(small, method: str) -> None:
    mesh, anchors = small
    setup = Setup(Body(mesh, anchors))
    sim = build(method, setup)
    with pytest.raises(ParameterError, match="state must be a State .*got None"):
        sim.step(None, setup.forces())  # AttributeError: 'NoneType' has no attribute 'check'
    with pytest.raises(ParameterError, match=r"state must be a State .*got ndarray"):
        sim.step(np.zeros((mesh.n_nodes, 3)), setup.forces())
    with pytest.raises(ParameterError, match=r"forces must be an array of numbers.*got 'g'"):
        sim.step(sim.init_state(), "g")  # ValueError of np.asarray
    huge = np.zeros((mesh.n_nodes, 3))
    huge[4, 1] = 1e300  # NNWarp: "force on node 0 is not finite"; full: "force_scale ..."
    with pytest.raises(ParameterError, match=r"force on node 4 must be at most 1e\+30 N"):
        sim.step(sim.init_state(), huge)
    with pytest.raises(ParameterError, match=r"force on node 4 must be at most 1e\+30 N"):
        sim.equilibrium(huge)
    huge[4, 1] = 1e150  # NNWarp: "force on node 4 is not finite: [inf, -inf, inf]"
    with pytest.raises(ParameterError, match=r"force on node 4 must be at most 1e\+30 N"):
        sim.equilibrium(huge)


def test_run_simulation_names_a_bad_simulator_state_or_size(small) -> None:
    mesh, anchors = small
    setup = Setup(Body(mesh, anchors))
    sim = build("linear", setup)
    f = setup.forces()
    with pytest.raises(ParameterError, match="sim must be a simulator .*got None"):
        run_simulation(None, f, 2)
    with pytest.raises(ParameterError, match="state must be a State .*got ndarray"):
        run_simulation(sim, f, 2, state=np.zeros((mesh.n_nodes, 3)))
    for size in (-1.0, float("nan"), "2"):  # the displacement limit was off or negative
        with pytest.raises(ParameterError, match="size must be a finite number > 0"):
            run_simulation(sim, f, 2, size=size)


@pytest.mark.parametrize("method", ["linear", "full", "corotational", "nnwarp", "rotation-strain"])
def test_assigning_integrator_or_rayleigh_of_a_built_simulator_is_refused(small, method) -> None:  # noqa: ANN001
    """The integrator (dt) and the Rayleigh damping are built into the damping, the step's
    matrix, its factor and kernels. Assigned on a built simulator they were half applied:
    the new dt in the time and the right-hand side, the old one in the factor, so u was
    1.81 (linear) and 2.7e3 (co-rotational) relative off a simulator built with the new
    dt after 5 steps, and 0.074 for a new damping. Now the assignment is refused (on the
    warped wrappers too, which read their linear model's) and the value is kept."""
    from nnwarp.sim.integrators import ImplicitEuler

    mesh, anchors = small
    sim = build(method, Setup(Body(mesh, anchors)))
    integrator, rayleigh = sim.integrator, sim.rayleigh
    with pytest.raises(ParameterError, match=r"integrator .*; build a new simulator"):
        sim.integrator = ImplicitEuler(0.005)
    with pytest.raises(ParameterError, match=r"rayleigh .*; build a new simulator"):
        sim.rayleigh = (1.0, 0.02)
    assert sim.integrator is integrator and sim.rayleigh == rayleigh == (4.0, 0.01)
    state = sim.step(sim.init_state(), Setup(Body(mesh, anchors)).forces())
    assert state.time == pytest.approx(integrator.dt)


def test_a_warped_states_linear_part_and_the_static_poses_are_checked(small) -> None:
    """A NaN in a state's carried linear state stepped to an all-NaN state unsaid; a
    missing aux or a string time failed inside the step; a start or pose of another mesh
    failed with an IndexError in the assembly, and NaN forces of a refinement read "no
    start has a finite energy"."""
    from dataclasses import replace

    mesh, anchors = small
    sim = NNWarpSimulator(mesh, anchors, load_shipped_net("neo-hookean"), young=2e3)
    f = Gravity().nodal_forces(mesh.X, mesh.node_volumes)
    state = sim.init_state()
    bad = dict(state.aux, u_linear=np.full((mesh.n_nodes, 3), np.nan))
    with pytest.raises(ParameterError, match=r"state.aux\['u_linear'\] of node 0 is not finite"):
        sim.step(replace(state, aux=bad), f)
    with pytest.raises(ParameterError, match="state lacks the linear state"):
        sim.step(replace(state, aux=None), f)
    with pytest.raises(ParameterError, match="state.time must be a number"):
        sim.step(replace(state, time="0"), f)
    short = np.zeros((mesh.n_nodes - 1, 3))
    with pytest.raises(ParameterError, match="the rotated start a must have shape"):
        sim.static_starts(f, a=short)
    with pytest.raises(ParameterError, match="refine start 'x' must have shape"):
        sim.refine_static({"x": short}, f, 2)
    with pytest.raises(ParameterError, match="force on node 0 is not finite"):
        sim.refine_static({"x": np.zeros((mesh.n_nodes, 3))}, np.full_like(f, np.nan), 2)
    with pytest.raises(ParameterError, match="the pose must have shape"):
        sim.static_error_estimate(short, f)
