"""What the dynamics take and refuse (found by a defect hunt): a reduced state resumed by
another instance of the body, a basis of another body, Newmark's start with an added
mass, Newmark's unstable parameters, time steps of the wrong kind, point forces partly on
anchors, a free-floating body's gravity."""

from __future__ import annotations

import io
import warnings

import numpy as np
import pytest
import scipy.sparse as sp

from nnwarp.errors import ParameterError
from nnwarp.fem.loads import PointForces
from nnwarp.mesh.anchors import anchors_where
from nnwarp.mesh.generate import box_beam
from nnwarp.sim.integrators import ImplicitEuler, Newmark
from nnwarp.sim.linear import LinearSimulator
from nnwarp.sim.reduced import ReducedLinearSimulator, linear_modes
from nnwarp.sim.run import run_simulation, start_state
from nnwarp.sim.state import State


@pytest.fixture(scope="module")
def beam():
    mesh = box_beam((3.0, 1.0, 1.0), (6, 2, 2))  # a square section: repeated bending modes
    return mesh, anchors_where(mesh, "x > 1.49")


def _saved(state: State) -> State:
    buffer = io.BytesIO()
    np.savez(buffer, **state.as_arrays())
    buffer.seek(0)
    return State.from_arrays(dict(np.load(buffer)))


def test_a_reduced_state_resumes_in_another_instance_of_the_body(beam) -> None:
    """Two instances' bases differed in the signs of modes whose largest entries tied (8
    of 20), and within repeated eigenvalues' eigenspaces; a saved state's modal
    coordinates were read in the new basis: 37 % off the uninterrupted run."""
    mesh, anchors = beam
    f = np.zeros((mesh.n_nodes, 3))
    f[:, 1] = -9.81 * mesh.node_volumes

    def make() -> ReducedLinearSimulator:
        return ReducedLinearSimulator(LinearSimulator(mesh, anchors, integrator=Newmark(0.01)), 20)

    whole = run_simulation(make(), f, 40).state
    half = run_simulation(make(), f, 20).state
    resumed = run_simulation(make(), f, 20, state=_saved(half)).state
    assert np.abs(resumed.u - whole.u).max() <= 1e-9 * np.abs(whole.u).max()
    # the basis of a state is checked, not assumed: coordinates of another basis (here
    # every sign flipped) or of none said are re-read from the nodal fields
    sim = make()
    state = _saved(half)
    own = sim.modal_state(state)[0]
    aux = {**state.aux, "q": -state.aux["q"], "modal_basis": -state.aux["modal_basis"]}
    other = State(state.u, state.v, state.acc, state.time, aux)
    np.testing.assert_allclose(sim.modal_state(other)[0], own, rtol=1e-8, atol=1e-14)
    aux.pop("modal_basis")
    np.testing.assert_allclose(sim.modal_state(other)[0], own, rtol=1e-8, atol=1e-14)


def test_a_basis_of_another_body_is_refused(beam) -> None:
    """A basis of E = 5e3 reused at 5e5 ran 106 x off; of density 1 at 10, 85 % off."""
    mesh, anchors = beam
    soft = LinearSimulator(mesh, anchors, young=5e3)
    modes = linear_modes(soft.K0, soft.M_op, 6)
    ReducedLinearSimulator(LinearSimulator(mesh, anchors, young=5e3), 6, modes=modes)
    for other in (dict(young=5e5), dict(young=5e3, density=10.0)):
        with pytest.raises(ParameterError, match="modes are not this body's"):
            ReducedLinearSimulator(LinearSimulator(mesh, anchors, **other), 6, modes=modes)
    empty = (np.zeros(0), np.zeros((soft.assembler.n_free, 0)))
    with pytest.raises(ParameterError, match="r must be an integer"):
        ReducedLinearSimulator(soft, 0, modes=empty)


def test_newmarks_start_takes_the_added_mass(beam) -> None:
    """The start solved with the body's mass alone: 2 x off, and the undamped run's total
    energy (0 at rest) sat at 2.2 against a load work of 10.8."""
    mesh, anchors = beam
    d = np.zeros(3 * mesh.n_nodes)
    tip = np.flatnonzero(mesh.X[:, 0] < -1.49)
    d[(3 * tip[:, None] + np.arange(3)).ravel()] = 5.0
    added = sp.diags(d).tocsr()
    f = np.zeros((mesh.n_nodes, 3))
    f[:, 1] = -1.0
    sim = LinearSimulator(
        mesh, anchors, integrator=Newmark(0.01), rayleigh=(0, 0), added_mass=added,
        factor_dtype=np.float64,
    )  # fmt: skip
    asm = sim.assembler
    M = (sim.M + added[asm.free_dofs][:, asm.free_dofs]).toarray()
    K, load = sim.K.toarray(), asm.restrict(f)
    state = start_state(sim, f)
    np.testing.assert_allclose(asm.restrict(state.acc), np.linalg.solve(M, load), rtol=1e-10)
    energies = []
    for _ in range(100):
        state = sim.step(state, f)
        u, v = asm.restrict(state.u), asm.restrict(state.v)
        energies.append(0.5 * v @ M @ v + 0.5 * u @ K @ u - load @ u)
    assert np.abs(energies).max() <= 1e-8 * abs(load @ u)


def test_newmarks_unstable_parameters_and_wrong_time_steps_are_named() -> None:
    """gamma 0.2 reached max |u| 3.7e25 in 2 s, beta 0.05 1.6e184 at dt 0.01; '0.01'
    failed later with a TypeError, an array made the time an array, 1e-200 divided by
    zero."""
    with pytest.raises(ParameterError, match=r"1/2 <= gamma <= 1"):
        Newmark(0.01, gamma=0.2)
    with pytest.warns(UserWarning, match="only conditionally stable"):
        Newmark(0.01, beta=0.05)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Newmark(0.01, beta=0.3025, gamma=0.6)  # damped and unconditionally stable
    for dt in ("0.01", np.array([0.01]), 1e-200, 1e200, True):
        with pytest.raises(ParameterError, match="time step dt must be a number"):
            ImplicitEuler(dt)
    assert type(Newmark(np.float32(0.01)).dt) is float


def test_a_point_force_on_an_anchored_node_is_said_to_move_nothing(beam) -> None:
    """PointForces([0, 54]) with node 54 anchored applied half, unsaid."""
    from nnwarp.sim.setup import Body, Setup

    mesh, anchors = beam
    node = int(anchors[0])
    free = int(np.setdiff1d(np.arange(mesh.n_nodes), anchors)[0])
    setup = Setup(
        Body(mesh, anchors), loads=(PointForces(np.array([free, node]), [0.0, -1.0, 0.0]),)
    )
    with pytest.warns(
        UserWarning, match=rf"point forces on 1 fixed node\(s\) \(first: node {node}\)"
    ):
        setup.forces()


def test_a_free_floating_bodys_gravity_is_bounded(beam) -> None:
    """1e31 ran; 1e200 failed naming a zero force direction."""
    from nnwarp.nn.nets import load_shipped_net
    from nnwarp.sim.floating import FreeFloatingSimulator

    mesh, _ = beam
    for g in (1e31, 1e200):
        with pytest.raises(ParameterError, match="gravity g must be at most 1e"):
            FreeFloatingSimulator(mesh, load_shipped_net("neo-hookean"), gravity=(0.0, -g, 0.0))
