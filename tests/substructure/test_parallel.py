"""Two-process substructured step: the same numbers as one process, errors and shutdown."""

import numpy as np
import pytest

from nnwarp.errors import ParameterError, SimulationError
from nnwarp.fem.loads import DirectionalField, Gravity
from nnwarp.mesh.anchors import anchors_where
from nnwarp.mesh.generate import box_beam
from nnwarp.nn.nets import load_shipped_net
from nnwarp.sim.integrators import ImplicitEuler
from nnwarp.substructure.domains import Domains
from nnwarp.substructure.parallel import _error_from, balanced_groups, merge_guard_stats
from nnwarp.substructure.simulate import SubstructuredSimulator

KW = dict(young=5e3, poisson=0.3, density=1.0, integrator=ImplicitEuler(0.01), rayleigh=(4, 0.01))


def _cut_beam(n_domains: int):
    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(12, 2, 2))
    anchors = anchors_where(mesh, "x < -2.9")
    cx = mesh.X[mesh.tets].mean(axis=1)[:, 0]
    labels = np.minimum(((cx + 3.0) / 6.0 * n_domains).astype(int), n_domains - 1)
    return mesh, anchors, Domains.from_labels(mesh, labels, anchors)


@pytest.fixture(scope="module")
def pair():
    mesh, anchors, dom = _cut_beam(4)
    net = load_shipped_net("neo-hookean")
    one = SubstructuredSimulator(mesh, anchors, dom, net, **KW)
    two = SubstructuredSimulator(mesh, anchors, dom, net, **KW, workers=2)
    yield mesh, one, two
    two.close()


def _gravity(mesh):
    return Gravity().nodal_forces(mesh.X, mesh.node_volumes)


def test_two_processes_step_like_one(pair):
    mesh, one, two = pair
    assert 0 < two.inner.split < two.stacked.mesh.n_nodes
    f = _gravity(mesh)
    a, b = one.init_state(), two.init_state()
    for _ in range(25):
        a, b = one.step(a, f), two.step(b, f)
    assert np.abs(a.u).max() > 0.1
    assert np.allclose(b.u, a.u, rtol=0, atol=1e-12)
    assert np.allclose(b.v, a.v, rtol=0, atol=1e-9)
    # Coverage counters of both groups add up to those of one simulator.
    sa, sb = one.guard_stats, two.guard_stats
    assert sb["frames"] == sa["frames"] == 25
    assert sb["per_frame"] == sa["per_frame"]
    assert sb["nodes_total"] == sa["nodes_total"]


def test_stepping_from_an_earlier_state_sends_it(pair):
    """A state that is not the one returned last (a branch, a restored checkpoint)
    goes to the worker whole, and the result is still the one-process result."""
    mesh, one, two = pair
    f = _gravity(mesh)
    a, b = one.init_state(), two.init_state()
    for _ in range(5):
        a, b = one.step(a, f), two.step(b, f)
    a_branch, b_branch = one.step(a, 2.0 * f), two.step(b, 2.0 * f)
    a_main, b_main = one.step(a, f), two.step(b, f)  # from the earlier state again
    assert np.allclose(b_branch.u, a_branch.u, rtol=0, atol=1e-12)
    assert np.allclose(b_main.u, a_main.u, rtol=0, atol=1e-12)
    assert not np.allclose(a_main.u, a_branch.u)


def test_a_new_field_reaches_the_worker(pair):
    mesh, one, two = pair
    field = DirectionalField((1.0, -1.0, 0.0), magnitude=9.81)
    one.set_field(field)
    two.set_field(field)
    f = field.nodal_forces(mesh.X, mesh.node_volumes)
    a, b = one.init_state(), two.init_state()
    for _ in range(10):
        a, b = one.step(a, f), two.step(b, f)
    assert np.allclose(b.u, a.u, rtol=0, atol=1e-12)
    one.set_field(Gravity())
    two.set_field(Gravity())


def test_a_state_rebuilt_around_the_last_u_is_sent(pair):
    """Only u's identity was checked: a state with the last u and zeroed velocities (a
    kinetic damping) kept the worker's old velocities (65 % off one process)."""
    from nnwarp.sim.state import State

    mesh, one, two = pair
    f = _gravity(mesh)
    a, b = one.init_state(), two.init_state()
    for _ in range(8):
        a, b = one.step(a, f), two.step(b, f)

    def at_rest(s: State) -> State:  # the domains' velocities too: the step reads those
        aux = dict(s.aux)
        for key in ("domain_v", "domain_acc", "domain_v_linear", "domain_acc_linear"):
            aux[key] = np.zeros_like(aux[key])
        return State(s.u, np.zeros_like(s.v), np.zeros_like(s.acc), s.time, aux)

    a, b = at_rest(a), at_rest(b)
    for _ in range(4):
        a, b = one.step(a, f), two.step(b, f)
    assert np.allclose(b.u, a.u, rtol=0, atol=1e-12)


def test_the_domains_state_cannot_be_edited_in_place(pair):
    """The step skips resending the very arrays it returned, so an edit in place (a
    kinetic damping written ``aux["domain_v"][:] = 0``) was silently lost (50 % off one
    process): the returned arrays are read-only, and an edit is a loud error."""
    mesh, _, two = pair
    b = two.step(two.init_state(), _gravity(mesh))
    for key in ("domain_u", "domain_v", "domain_acc", "domain_v_linear"):
        with pytest.raises(ValueError, match="read-only"):
            b.aux[key][:] = 0.0


@pytest.mark.parametrize("where", ["start", "finish"])
def test_an_interrupted_step_leaves_the_worker_in_step(pair, monkeypatch, where):
    """A Ctrl-C in a step left its answer in the pipe: every later command read the one
    before's (a step 2.8 % off, then a TypeError); one in its start had the next step go
    on from the worker's state one step ahead (2.4 % off)."""
    mesh, one, two = pair
    f = _gravity(mesh)
    a, b = one.init_state(), two.init_state()
    for _ in range(3):
        a, b = one.step(a, f), two.step(b, f)
    worker = two.inner.worker
    name = "start_step" if where == "start" else "finish_step"
    real = getattr(type(worker), name)

    def interrupted(self, *args):
        if where == "start":
            real(self, *args)  # sent: the interrupt comes after
        raise KeyboardInterrupt

    monkeypatch.setattr(type(worker), name, interrupted)
    with pytest.raises(KeyboardInterrupt):
        two.step(b, f)
    monkeypatch.undo()
    for _ in range(3):
        a, b = one.step(a, f), two.step(b, f)
    assert np.allclose(b.u, a.u, rtol=0, atol=1e-12)
    two.init_state()  # the init's answer is its own


def test_worker_errors_are_raised_here(pair):
    _, _, two = pair
    with pytest.raises(ParameterError, match="domain-group worker: unknown command"):
        two.inner.worker.call("no-such-command")
    err = _error_from("SimulationError", "blew up", 7)
    assert isinstance(err, SimulationError) and err.frame == 7
    assert isinstance(_error_from("ValueError", "bad", None), ValueError)


def _two_processes(n_domains: int = 3):
    """(mesh, its substructured simulator stepping the domain groups in two processes)."""
    mesh, anchors, dom = _cut_beam(n_domains)
    net = load_shipped_net("neo-hookean")
    return mesh, SubstructuredSimulator(mesh, anchors, dom, net, **KW, workers=2)


def test_closed_worker_stops_and_refuses_steps():
    mesh, two = _two_processes()
    with two as sim:
        state = sim.step(sim.init_state(), _gravity(mesh))
        process = sim.inner.worker._process
    assert process.poll() is not None  # the worker has exited
    with pytest.raises(ParameterError, match="closed"):
        sim.step(state, _gravity(mesh))


def test_a_dead_worker_is_a_simulation_error():
    mesh, sim = _two_processes()
    state = sim.step(sim.init_state(), _gravity(mesh))
    sim.inner.worker._process.kill()
    sim.inner.worker._process.wait(5.0)
    with pytest.raises(SimulationError, match="domain-group worker .*died"):
        sim.step(state, _gravity(mesh))
    with pytest.raises(ParameterError, match="closed"):
        sim.step(state, _gravity(mesh))


def test_a_ctrl_c_is_the_parents_not_the_workers():
    """Ctrl-C reaches the terminal's whole process group: the worker died with a
    KeyboardInterrupt traceback beside the parent's own clean stop. It ignores SIGINT
    now, steps on, and goes when the parent closes it."""
    import os
    import signal
    import time

    mesh, two = _two_processes()
    with two as sim:
        state = sim.step(sim.init_state(), _gravity(mesh))
        process = sim.inner.worker._process
        os.kill(process.pid, signal.SIGINT)
        time.sleep(0.5)
        assert process.poll() is None
        sim.step(state, _gravity(mesh))
    assert process.poll() is not None


def test_bad_worker_requests():
    mesh, anchors, dom = _cut_beam(3)
    net = load_shipped_net("neo-hookean")
    with pytest.raises(ParameterError, match="workers must be 1 or 2"):
        SubstructuredSimulator(mesh, anchors, dom, net, **KW, workers=3)
    with pytest.raises(ParameterError, match="modes"):
        SubstructuredSimulator(mesh, anchors, dom, net, **KW, workers=2, modes=10)
    one_mesh, one_anchors, one_dom = _cut_beam(1)
    with pytest.raises(ParameterError, match="at least two domains"):
        SubstructuredSimulator(one_mesh, one_anchors, one_dom, net, **KW, workers=2)


def test_balanced_groups_split_the_load_and_keep_the_root_first():
    _, _, dom = _cut_beam(5)
    sizes = np.array([10.0, 40.0, 30.0, 20.0, 25.0])
    first, second = balanced_groups(dom, sizes)
    assert sorted(first + second) == list(range(5))
    assert dom.root in first
    assert abs(sizes[first].sum() - sizes[second].sum()) <= sizes.max()
    rank = list(dom.order)
    assert first == sorted(first, key=rank.index)


def test_merged_guard_stats_add_per_frame():
    a = {"policy": "clamp", "frames": 3, "per_frame": [0, 2, 1], "features_last": ["|a|"]}
    b = {"policy": "clamp", "frames": 3, "per_frame": [0, 0, 4], "features_last": ["angle"]}
    m = merge_guard_stats([a, b])
    assert m["per_frame"] == [0, 2, 5]
    assert (m["frames_outside"], m["nodes_total"], m["nodes_max"], m["nodes_last"]) == (
        2,
        7,
        5,
        5,
    )
    assert m["features_last"] == ["|a|", "angle"]


class _ScriptField(Gravity):
    """A force field class the worker cannot import (it lives in a test module)."""


def test_a_set_up_the_worker_cannot_read_is_reported():
    mesh, anchors, dom = _cut_beam(3)
    with pytest.raises(ModuleNotFoundError, match="domain-group worker.*reading"):
        SubstructuredSimulator(
            mesh, anchors, dom, load_shipped_net("neo-hookean"), **KW, field=_ScriptField(),
            workers=2,
        )  # fmt: skip


def test_a_group_frame_is_the_whole_frame_restricted():
    """A group's mesh, clamped nodes, length scales and static features are the rows of
    the whole stack's; a group must be stacked in one run."""
    from nnwarp.substructure.stacked import DomainWarpFrame, StackedDomains

    mesh, anchors, dom = _cut_beam(4)
    first, second = balanced_groups(dom, np.array([len(dom.domain_nodes(k)) for k in range(4)]))
    st = StackedDomains(mesh, dom, anchors, np.array(first + second))
    whole = DomainWarpFrame(st)
    static = whole.static(Gravity(), 0.3).array
    for members in (first, second):
        nodes, part, clamped = st.group(members)
        frame = DomainWarpFrame(st, members)
        assert np.array_equal(part.X, st.mesh.X[nodes])
        assert np.array_equal(np.sort(clamped + nodes.start), np.sort(
            st.anchors[(st.anchors >= nodes.start) & (st.anchors < nodes.stop)]
        ))  # fmt: skip
        assert part.n_tets == sum(len(dom.domain_tets(k)) for k in members)
        np.testing.assert_array_equal(frame.radius, whole.radius[nodes])
        np.testing.assert_allclose(frame.static(Gravity(), 0.3).array, static[nodes], atol=1e-12)
    with pytest.raises(ParameterError, match="not stacked next to each other"):
        st.group([int(st.order[0]), int(st.order[2])])
    with pytest.raises(ParameterError, match="permutation"):
        StackedDomains(mesh, dom, anchors, np.array([0, 1, 1, 2]))
