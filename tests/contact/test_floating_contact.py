"""A free-floating body with contact: a soft cube dropped on a plane bounces without
popping, comes to rest on a face within 3 s and sags by its own weight; a cube put on
the plane stays there (no hopping); and the figures of `nnwarp.contact.measure`."""

from __future__ import annotations

import numpy as np
import pytest

from nnwarp.contact.colliders import Plane
from nnwarp.contact.floating import FloatingContactSimulator
from nnwarp.contact.measure import jump_ratio, penetration, rest_time
from nnwarp.errors import ParameterError
from nnwarp.mesh.generate import box_beam
from nnwarp.nn.nets import load_shipped_net
from nnwarp.nn.rotation import rotations_from_curl
from nnwarp.sim.floating import FreeFloatingSimulator
from nnwarp.sim.integrators import ImplicitEuler
from nnwarp.sim.rigid import GroundPlane

DT = 0.005
SIZE = 0.4
YOUNG, DENSITY = 1e5, 100.0
KW = dict(
    young=YOUNG, poisson=0.3, density=DENSITY, integrator=ImplicitEuler(DT), rayleigh=(2.0, 1e-3)
)


@pytest.fixture(scope="module")
def cube():
    return box_beam(size=(SIZE,) * 3, resolution=(4, 4, 4), center=(0.1, 0.5, -0.2))


@pytest.fixture(scope="module")
def net():
    return load_shipped_net("neo-hookean")


def _sim(cube, net, **kw) -> FloatingContactSimulator:
    base = FreeFloatingSimulator(cube, net, contact_radius=0.05, contact_duration=0.02, **KW)
    return FloatingContactSimulator(base, [Plane([0, 0, 0], [0, 1, 0], friction=0.5)], **kw)


def test_drop_bounces_comes_to_rest_on_a_face_without_popping(cube, net):
    sim = _sim(cube, net, restitution=0.5)
    tilt = rotations_from_curl(np.array([[0.3, 0.2, 0.5]]))[0]
    low = ((cube.X - sim.centre) @ tilt.T)[:, 1].min()
    state = sim.init_state(
        position=(0.0, 0.3 - low, 0.0), rotation=tilt, angular_velocity=(0.5, 1.0, -0.4)
    )
    x0, v0 = sim.world_positions(state), state.v
    ke, vy, depth, jumps, count = [], [], [], [], []
    for _ in range(int(1.4 / DT)):
        state = sim.step(state)
        x1 = sim.world_positions(state)
        ke.append(sim.kinetic_energy(state))
        vy.append(sim.rigid_state(state).velocity[1])
        depth.append(penetration(sim.colliders, x1))
        jumps.append(jump_ratio(x0, x1, v0, state.v, DT, 1e-6 * SIZE))
        count.append(int(state.aux["contact_count"]))
        x0, v0 = x1, state.v
    first = int(np.argmax(np.asarray(count) > 0))
    assert 40 < first < 60  # falls ~0.3 m in ~0.25 s
    assert max(vy[first : first + 3]) > 0.5  # it bounces (e = 0.5 of ~2.4 m/s, less spin)
    times = DT * np.arange(1, len(ke) + 1)
    rest = rest_time(times, np.asarray(ke), ke[first - 1])
    assert rest - times[first] < 1.0  # at rest (KE < 1 % of the impact's) within 1 s
    assert ke[-1] < 1e-5 * ke[first - 1]  # and stays: no hopping, no chatter
    assert max(depth) <= 0.01 * SIZE and depth[-1] < 1e-9
    assert max(jumps) <= 3.0  # no popping
    # on a face: one body axis is vertical, and the lowest face's 25 nodes lie on the
    # plane (to 1 % of the size: the patch load pushes the face in a little, unevenly)
    R = sim.rigid_state(state).rotation
    assert np.abs(R[1]).max() == pytest.approx(1.0, abs=1e-3)
    y = np.sort(sim.world_positions(state)[:, 1])
    assert y[0] > -1e-9 and y[24] < 0.01 * SIZE and y[25] > 0.2 * SIZE


def test_resting_cube_stays_put_and_sags_by_its_weight(cube, net):
    """Put on the plane at rest, it does not hop (the ground plane's impulses made it
    rebound by g dt^2 each step) and settles with the centre lowered by the order of the
    self-weight compression of a column, rho g (3 L^2 / 8) / E, bottom to centre."""
    sim = _sim(cube, net)
    lift = sim.centre[1] - cube.X[:, 1].min()
    state = sim.init_state(position=(0.0, lift, 0.0))
    heights, up = [], []
    for _ in range(200):
        state = sim.step(state)
        rigid = sim.rigid_state(state)
        heights.append(sim.mass_centre(state)[1])
        up.append(rigid.velocity[1])
    # no hopping: the ground plane's impulses sent it up at ~g dt = 0.05 m/s each step
    assert max(up) < 1e-3 * 9.81 * DT
    sag = lift - heights[-1]
    column = DENSITY * 9.81 * (3 * SIZE**2 / 8) / YOUNG
    # measured 0.51 of it: the estimate ignores the sides' lateral support and the patch
    # load's spread over the lowest 5 cm
    assert 0.3 * column < sag < 1.2 * column
    assert np.ptp(heights[-50:]) < 1e-2 * column, (sag, column)  # settled
    assert penetration(sim.colliders, sim.world_positions(state)) < 1e-12


def test_bad_set_ups_raise(cube, net):
    with pytest.raises(ParameterError, match="own ground"):
        FloatingContactSimulator(FreeFloatingSimulator(cube, net, ground=GroundPlane(), **KW), [])
    base = FreeFloatingSimulator(cube, net, **KW)
    with pytest.raises(ParameterError, match="restitution"):
        FloatingContactSimulator(base, [], restitution=2.0)
    with pytest.raises(ParameterError, match="rest_speed"):
        FloatingContactSimulator(base, [], rest_speed=-1.0)
    # a string was float()'s ValueError, naming neither the parameter nor the value
    with pytest.raises(ParameterError, match="restitution must be a number, got '0.3x'"):
        FloatingContactSimulator(base, [], restitution="0.3x")
    with pytest.raises(ParameterError, match="margin must be a number, got 'wide'"):
        FloatingContactSimulator(base, [], margin="wide")
    with pytest.raises(ParameterError, match="FreeFloatingSimulator"):
        FloatingContactSimulator(object(), [])  # type: ignore[arg-type]


def test_one_collider_is_a_list_of_one_and_a_start_inside_it_is_refused(cube, net):
    base = FreeFloatingSimulator(cube, net, **KW)
    plane = Plane([0, 0, 0], [0, 1, 0])
    sim = FloatingContactSimulator(base, plane)
    assert sim.colliders == (plane,)
    sim.init_state()  # the cube's lowest face at y = 0.3: clear of the plane
    # 0.1 m into the plane: the first step would throw it out at 0.1 / dt = 20 m/s
    with pytest.raises(ParameterError, match=r"starts inside collider #1 \(Plane\): 25 of"):
        sim.init_state(position=sim.centre - np.array([0.0, 0.4, 0.0]))


def test_measures():
    x0 = np.zeros((3, 3))
    x1 = np.array([[0.01, 0, 0], [0.0, 0.0, 0.0], [0.0, 0.03, 0.0]])
    v0 = np.array([[1.0, 0, 0], [0, 0, 0], [0, 1.0, 0]])
    v1 = np.array([[2.0, 0, 0], [0, 0, 0], [0, 0.0, 0]])
    assert jump_ratio(x0, x1, v0, v1, 0.01, 1e-9) == pytest.approx(3.0)  # node 2: 0.03 / 0.01
    assert jump_ratio(x0, x0, v0, v1, 0.01, 1e-9) == 0.0
    assert penetration([Plane([0, 0.02, 0], [0, 1, 0])], x1) == pytest.approx(0.02)
    t = np.arange(1.0, 6.0)
    assert rest_time(t, np.array([5.0, 0.0, 2.0, 0.01, 0.0]), 100.0) == 4.0
    assert rest_time(t, np.array([5.0, 0.0, 2.0, 0.01, 1.0]), 100.0) == float("inf")
    with pytest.raises(ParameterError):
        jump_ratio(x0, x1, v0, v1, 0.0, 1e-9)


@pytest.mark.parametrize("e", [1.0, 0.5])
def test_an_impact_gives_back_at_most_the_energy_it_arrived_with(net, e):
    """A frictionless cube dropped 0.5 m: the rigid frame's energy per mass g y + v^2/2
    never grows from one step to the next, the impact step included (it bounced 6 %
    higher each time at e = 1: the rebound took the end-of-step speed and moved the
    pose with it, turning round above the plane), and the first rebound keeps about
    e^2 of it (implicit Euler's free flight loses g^2 dt^2 / 2 a step besides)."""
    cube = box_beam(size=(SIZE,) * 3, resolution=(3, 3, 3), center=(0.0, 0.0, 0.0))
    base = FreeFloatingSimulator(cube, net, young=1e6, density=DENSITY, contact_radius=0.05)
    sim = FloatingContactSimulator(base, [Plane([0, 0, 0], [0, 1, 0], friction=0.0)], restitution=e)
    state = sim.init_state(position=(0.0, 0.5 + SIZE / 2, 0.0))
    g = 9.81
    heights, energy, impacts = [], [], 0
    for _ in range(int(1.2 / base.dt)):
        state = sim.step(state)
        rigid = sim.rigid_state(state)
        heights.append(rigid.position[1] - SIZE / 2)
        energy.append(g * rigid.position[1] + 0.5 * float(rigid.velocity @ rigid.velocity))
        impacts += sim.last_rigid.rows.size > 0
    assert impacts >= 1
    assert np.all(np.diff(energy) <= 1e-9 * energy[0])
    first = int(np.argmin(heights[:40]))
    apex = max(heights[first:])
    flight = 0.5 * g**2 * base.dt**2 / g  # height lost per step of free flight
    assert apex <= e**2 * 0.5 + 1e-9
    assert apex >= e**2 * (0.5 - 64 * flight) - 0.02
