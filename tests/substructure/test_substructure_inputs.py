"""What the substructured simulator takes and refuses (found by a defect hunt): Newmark,
anchors the domains were not made with, a comparison's merged domains, the frame a
failure names."""

from __future__ import annotations

import numpy as np
import pytest

from nnwarp.errors import ParameterError, SimulationError
from nnwarp.fem.loads import Gravity, load_forces
from nnwarp.mesh.anchors import anchors_where
from nnwarp.mesh.generate import beam_shape, beam_shape_domains
from nnwarp.mesh.io import write_domains
from nnwarp.nn.nets import load_shipped_net
from nnwarp.sim.integrators import ImplicitEuler, Newmark
from nnwarp.sim.run import run_simulation
from nnwarp.substructure.domains import Domains
from nnwarp.substructure.simulate import SubstructuredSimulator

RES = (12, 2, 2)


@pytest.fixture(scope="module")
def t_shape():
    mesh = beam_shape("T", resolution=RES)
    anchors = anchors_where(mesh, "x < -2.99")
    return mesh, anchors, Domains.from_labels(mesh, beam_shape_domains("T", RES), anchors)


def test_newmark_is_refused(t_shape) -> None:
    """No consistent start and the warped trajectory's own Newmark rates: one domain over
    the whole beam was 50 % off full-space NNWarp at frame 0, its acceleration 4.6e3
    against 5.45."""
    mesh, anchors, domains = t_shape
    net = load_shipped_net("neo-hookean")
    with pytest.raises(ParameterError, match="implicit Euler only, got 'newmark'"):
        SubstructuredSimulator(mesh, anchors, domains, net, integrator=Newmark(0.01))


def test_anchors_outside_the_root_domain_are_refused(t_shape) -> None:
    """They were mapped by searchsorted onto the root's nodes: the given anchors moved
    and nodes at x = 2..3 were held instead (or an IndexError)."""
    mesh, anchors, domains = t_shape
    arm = anchors_where(mesh, "y > 1.9")
    with pytest.raises(ParameterError, match=r"anchor\(s\) lie outside the root domain 0"):
        SubstructuredSimulator(mesh, arm, domains, load_shipped_net("neo-hookean"))


def test_a_free_body_is_refused_saying_anchors_are_needed(t_shape) -> None:
    """A free-floating body's domains (a root by the centre of mass) failed in the root's
    features as "domain0: the anchor set is empty"; the refusal now says why."""
    mesh, _, _ = t_shape
    free = Domains.from_labels(mesh, beam_shape_domains("T", RES), None)
    with pytest.raises(ParameterError, match="needs anchors .* free-floating body"):
        SubstructuredSimulator(mesh, [], free, load_shipped_net("neo-hookean"))


def test_a_comparison_says_its_domains_were_merged(t_shape, tmp_path) -> None:
    """Every warning of the file was ignored: a T of three domains ran as one, unsaid."""
    from nnwarp.evaluate.compare import comparison_domains

    mesh, _, _ = t_shape
    path = tmp_path / "t.domains.txt"
    write_domains(path, beam_shape_domains("T", RES))
    base = anchors_where(mesh, "x < -2.99")
    arms = np.union1d(base, anchors_where(mesh, "x > 2.49 and y > 1.49"))
    with pytest.warns(UserWarning, match="anchors lie in 2 domains"):
        assert comparison_domains(mesh, arms, str(path)).n_domains == 2
    assert comparison_domains(mesh, base, str(path)).n_domains == 3


def test_a_failure_names_the_frame_of_its_run(t_shape) -> None:
    """The frame was the simulator's step count over every run: the same failure read
    frame 17 in the first run and 34 in the second."""
    mesh = beam_shape("T", resolution=(24, 4, 4))
    anchors = anchors_where(mesh, "x < -2.9")
    domains = Domains.from_labels(mesh, beam_shape_domains("T", (24, 4, 4)), anchors)
    sim = SubstructuredSimulator(
        mesh, anchors, domains, load_shipped_net("neo-hookean"), young=5.0,
        integrator=ImplicitEuler(0.01), rayleigh=(4, 0.01),
    )  # fmt: skip
    frames = []
    for _ in range(2):
        with pytest.raises(SimulationError) as caught:
            run_simulation(sim, load_forces(Gravity(), mesh), 100)
        frames.append(caught.value.frame)
    assert frames[0] == frames[1] and 0 < frames[0] < 99
