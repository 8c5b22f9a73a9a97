"""Simulators with contact: the soft beam sagging onto a plane stays above it and comes
to rest; NNWarp's linear state follows the correction; full FEM with the same contact."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from nnwarp.contact.colliders import Box, Plane, Sphere
from nnwarp.contact.simulator import ContactSimulator, contact_nodes
from nnwarp.errors import ParameterError
from nnwarp.mesh.load import load_mesh
from nnwarp.sim.registry import build
from nnwarp.sim.run import run_simulation
from nnwarp.sim.setup import Body, Setup, Stepping
from nnwarp.sim.state import State

LENGTH = 6.0  # the generated beam spans x in [-3, 3]
FLOOR = -1.3


@pytest.fixture(scope="module")
def setup() -> Setup:
    mesh, anchors = load_mesh("beam", None, (12, 2, 2))
    return Setup(Body(mesh, anchors, young=2e3))


def _lowest(setup: Setup, u: np.ndarray) -> float:
    return float((setup.mesh.X + u)[:, 1].min())


@pytest.mark.parametrize("method", ["linear", "nnwarp"])
def test_beam_sags_onto_the_plane_stays_above_it_and_settles(setup, method):
    floor = Plane([0.0, FLOOR, 0.0], [0.0, 1.0, 0.0], friction=0.5)
    sim = ContactSimulator(build(method, setup), [floor])
    lowest: list[float] = []
    r = run_simulation(
        sim, setup.forces(), 400, after_step=lambda k, b, n, f: lowest.append(_lowest(setup, n.u))
    )
    assert min(lowest) >= FLOOR - 0.01 * LENGTH
    assert sim.contact_steps > 300 and sim.last.nodes.size >= 3  # it lies on the floor
    # resting contact: no hopping, the kinetic energy dies out
    assert r.kinetic_energy[-1] < 1e-6 * r.kinetic_energy.max()
    free = run_simulation(build(method, setup), setup.forces(), 300)
    assert _lowest(setup, free.state.u) < FLOOR - 1.0  # without the floor it falls far below


@pytest.mark.parametrize("method", ["linear", "nnwarp"])
def test_resting_contact_settles_under_newmark(setup, method):
    """Under Newmark the moved nodes take backward differences, as under implicit
    Euler: Newmark's own update gave a node held on the floor v1 = -v0, a two-step
    oscillation its trapezoidal rule never damps (NNWarp kept 0.6 J of kinetic energy
    after 400 frames, linear 2e-5 J, against 4e-9 and 2e-10 under implicit Euler)."""
    newmark = Setup(setup.body, Stepping(integrator="newmark"))
    floor = Plane([0.0, FLOOR, 0.0], [0.0, 1.0, 0.0], friction=0.5)
    sim = ContactSimulator(build(method, newmark), [floor])
    r = run_simulation(sim, newmark.forces(), 300)
    assert sim.last.nodes.size >= 3  # it lies on the floor
    assert r.kinetic_energy[-1] < 1e-5 * r.kinetic_energy.max()
    assert np.abs(r.state.v[sim.last.nodes, 1]).max() < 1e-3


def test_nnwarp_linear_state_and_velocities_follow_the_correction(setup):
    floor = Plane([0.0, -0.8, 0.0], [0.0, 1.0, 0.0])
    sim = ContactSimulator(build("nnwarp", setup), [floor])
    f = setup.forces()
    state = sim.init_state()
    while not sim.last.active:
        before = state
        state = sim.step(state, f)
    raw = sim.sim.step(before, f)  # the same step without contact
    rows = sim.last.nodes
    delta = state.u - raw.u
    np.testing.assert_allclose(state.aux["u_linear"] - raw.aux["u_linear"], delta, atol=1e-12)
    # the correction is the step's response to forces on the contact nodes only, which
    # push along the (frictionless) floor's normal: A delta = P^T r
    linear = sim.sim.linear
    asm = linear.assembler
    force = asm.expand(linear.system @ asm.restrict(delta))
    others = np.setdiff1d(np.arange(setup.mesh.n_nodes), rows)
    biggest = np.abs(force).max()
    assert np.abs(force[others]).max() < 1e-5 * biggest
    assert np.abs(force[rows][:, [0, 2]]).max() < 1e-5 * biggest
    assert force[rows, 1].min() > 0
    assert np.abs(delta[others]).max() > 1e-3 * np.abs(delta[rows]).max()  # the body moves
    dt = sim.integrator.dt
    np.testing.assert_allclose(state.v, (state.u - before.u) / dt, atol=1e-9)
    a0 = before.aux["u_linear"]
    np.testing.assert_allclose(
        state.aux["v_linear"][rows], (state.aux["u_linear"] - a0)[rows] / dt, atol=1e-9
    )
    assert floor.signed_distance(setup.mesh.X[rows] + state.u[rows])[0].min() >= -1e-12


def test_full_fem_takes_the_same_contact(setup):
    ball = Sphere([-2.0, -1.6, 0.0], 0.8)
    sim = ContactSimulator(build("full", setup), [ball])
    r = run_simulation(sim, setup.forces(), 40)
    assert sim.contact_steps > 0
    d = ball.signed_distance(setup.mesh.X + r.state.u)[0]
    assert d[contact_nodes(sim)].min() >= -1e-12


def test_contact_nodes_are_the_free_boundary(setup):
    sim = build("linear", setup)
    nodes = contact_nodes(sim)
    assert np.intersect1d(nodes, setup.anchors).size == 0
    assert np.all(np.isin(nodes, setup.mesh.boundary_nodes))
    assert nodes.size == setup.mesh.boundary_nodes.size - setup.anchors.size


def test_static_solves_are_refused(setup):
    sim = ContactSimulator(build("linear", setup), [Plane([0, -1, 0], [0, 1, 0])])
    with pytest.raises(ParameterError, match="time steps only"):
        sim.equilibrium(setup.forces())
    with pytest.raises(ParameterError, match="already has contact"):
        ContactSimulator(sim, [])


def test_a_body_inside_a_collider_at_rest_is_refused(setup):
    ContactSimulator(build("linear", setup), [Plane([0, -0.5, 0], [0, 1, 0])])  # touching
    # the plane y = 0 through the beam: the first steps would push half of it out
    with pytest.raises(ParameterError, match=r"inside collider #2 \(Plane\) at rest: \d+ of"):
        ContactSimulator(
            build("linear", setup), [Sphere([0, -9, 0], 1), Plane([0, 0, 0], [0, 1, 0])]
        )


def test_nodes_held_in_some_components_stay_on_the_floor():
    """A roller on the back face (z held) sank 2 cm through the floor plane while every
    other node stayed on it: such nodes were left out of contact."""
    from nnwarp.mesh.anchors import component_dofs

    mesh, anchors = load_mesh("beam", None, (12, 2, 2))
    roller = np.setdiff1d(np.flatnonzero(mesh.X[:, 2] < -0.49), anchors)
    setup = Setup(Body(mesh, anchors, young=2e3, fixed_dofs=component_dofs(roller, "z")))
    floor = Plane([0, -1.0, 0], [0, 1, 0])
    sim = ContactSimulator(build("linear", setup), floor)
    assert np.isin(roller[np.isin(roller, mesh.boundary_nodes)], sim.response.nodes).all()
    r = run_simulation(sim, setup.forces(), 60)
    assert sim.contact_steps > 0 and sim.unresolved_steps == 0
    x = mesh.X + r.state.u
    assert x[roller, 1].min() >= -1.0 - 1e-12 and x[:, 1].min() >= -1.0 - 1e-12
    np.testing.assert_array_equal(r.state.u[roller, 2], 0.0)  # held where it slides


def test_a_node_left_inside_the_colliders_is_warned_about_once(setup):
    """Where the sweeps cannot free a node (`ContactReport.remaining`: a block sunk into
    the floor cycles its pushes, tests/contact/test_response.py), the run says so once
    and counts the steps."""
    floor = Plane([0, -1.0, 0], [0, 1, 0])
    block = Box([-3.6, -1.02, -1.0], [-2.5, -0.6, 1.0])  # sunk 2 cm, under the free end
    sim = ContactSimulator(build("linear", setup), [floor, block])
    state = sim.init_state()
    state = State(state.u, state.v, state.acc, 0.0, dict(state.aux))
    X = setup.mesh.X
    end = np.flatnonzero((X[:, 0] < -2.9) & (X[:, 1] < -0.49))  # the free end's bottom edge
    u = np.zeros_like(X)
    u[end] = [0.45, -0.495, 0.0]  # just inside the block's side, 5 mm above the floor
    moved = State(u, np.zeros_like(u), np.zeros_like(u), 0.01, dict(state.aux))
    sim.sim.step = lambda s, f: moved  # the step that ends there
    with pytest.warns(UserWarning, match=r"contact left \d+ node\(s\) up to 0.02 inside the"):
        sim.step(state, setup.forces())
    assert sim.last.remaining.size == end.size and sim.unresolved_steps == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # counted, not warned again
        sim.step(state, setup.forces())
    assert sim.unresolved_steps == 2 and sim.max_remaining == pytest.approx(0.02)


def test_a_modal_reduced_simulator_is_refused(setup):
    """Contact's correction of a few nodes never reached a reduced simulator's modal
    coordinates, from which its next step starts: the beam sank 1.6 m through the floor,
    unsaid. It is refused, alone and as a body of several."""
    from nnwarp.contact.bodies import MultiBodySimulator
    from nnwarp.nn.nets import load_shipped_net
    from nnwarp.sim.reduced import ReducedNNWarpSimulator

    net = load_shipped_net("neo-hookean")
    reduced = ReducedNNWarpSimulator(setup.mesh, setup.body.anchors, net, 5, young=2e3)
    floor = Plane([0.0, FLOOR, 0.0], [0.0, 1.0, 0.0])
    with pytest.raises(ParameterError, match="modal-reduced"):
        ContactSimulator(reduced, [floor])
    with pytest.raises(ParameterError, match="^beam: contact cannot step a modal-reduced"):
        MultiBodySimulator([reduced], [1.0], [floor], names=["beam"])


@pytest.mark.parametrize("components", ["xyz", "y"])
def test_a_prescribed_motion_into_a_collider_is_reported(components):
    """A beam's end driven 1 m down through a floor 0.9 below it cannot be pushed out: it
    is warned about and counted, whether the motion holds the end in y only or in all
    three components (those nodes were anchors, not contact nodes: 0.6 m inside the
    floor, no warning, unresolved_steps 0); the other nodes stay above the floor."""
    from nnwarp.scene import Scene, build_simulator

    scene = {
        "mesh": {"generator": "beam", "resolution": [12, 2, 2], "anchors": "x > 2.9"},
        "material": {"young": 2e3},
        "method": {"name": "linear"},
        "constraints": [
            {
                "where": "x < -2.999",
                "components": components,
                "displacement": [0.0, -1.0, 0.0],
                "ramp": 0.3,
            }
        ],
        "colliders": [{"type": "plane", "point": [0.0, -0.9, 0.0], "normal": [0.0, 1.0, 0.0]}],
    }
    built = build_simulator(Scene.from_dict(scene))
    sim = built.simulator
    with pytest.warns(UserWarning, match=r"contact left \d+ node\(s\) up to"):
        r = run_simulation(sim, built.forces, 40)
    assert sim.unresolved_steps > 20 and sim.max_remaining == pytest.approx(0.6, rel=1e-6)
    X = sim.mesh.X
    end = X[:, 0] < -2.999
    others = np.setdiff1d(sim.mesh.boundary_nodes, np.flatnonzero(end))
    assert (X + r.state.u)[others, 1].min() >= -0.9 - 1e-9
    np.testing.assert_allclose(r.state.u[end, 1], -1.0)  # the motion is kept


def test_only_the_components_a_correction_moves_take_backward_differences(setup):
    """Under Newmark a node pushed out along y takes v_y = (u1 - u0) / dt, while its x
    and z keep the step's own rates (a held component, a prescribed motion's, took the
    backward difference too, not its motion's rate)."""
    from nnwarp.contact.simulator import corrected_state

    newmark = Setup(setup.body, Stepping(integrator="newmark"))
    sim = build("linear", newmark)
    before = sim.step(sim.init_state(), newmark.forces())
    new = sim.step(before, newmark.forces())
    row = int(np.argmin(setup.mesh.X[:, 1]))
    delta = np.zeros_like(new.u)
    delta[row, 1] = 0.01
    out = corrected_state(sim, sim.integrator, before, new, delta, np.array([row]))
    dt = sim.integrator.dt
    assert out.v[row, 1] == pytest.approx((new.u[row, 1] + 0.01 - before.u[row, 1]) / dt)
    assert out.v[row, 0] == new.v[row, 0] and out.v[row, 2] == new.v[row, 2]
    assert out.acc[row, 0] == new.acc[row, 0]
    assert out.v[row, 1] != new.v[row, 1]
