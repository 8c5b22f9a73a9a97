"""`choose_static`: every candidate's static pose, the smallest figure chosen."""

from __future__ import annotations

import numpy as np
import pytest

from nnwarp.errors import ParameterError
from nnwarp.evaluate.choice import choose_static
from nnwarp.evaluate.metrics import relative_l2
from nnwarp.fem.loads import Gravity
from nnwarp.mesh.generate import beam_shape_domains
from nnwarp.mesh.load import beam_like
from nnwarp.sim.full import solve_static
from nnwarp.sim.setup import Body, Setup
from nnwarp.substructure.domains import Domains


@pytest.fixture(scope="module")
def tee():
    mesh, anchors = beam_like("T", (8, 2, 2))
    setup = Setup(Body(mesh, anchors, young=2e4), loads=(Gravity((0.0, -9.8, 0.0)),))
    domains = Domains.from_labels(mesh, beam_shape_domains("T", (8, 2, 2)), anchors)
    return setup, domains


def test_the_smallest_estimate_is_chosen_among_nets_and_substructured(tee):
    setup, domains = tee
    choice = choose_static(setup, domains=domains)
    assert list(choice.candidates) == ["nnwarp", "family", "substructured"]
    estimates = {k: c.estimate for k, c in choice.candidates.items()}
    assert choice.name == min(estimates, key=estimates.get)
    assert choice.u is choice.candidates[choice.name].u
    assert choice.reason.startswith(f"chose {choice.name}: the smallest estimate of nnwarp")
    # every candidate is a warp well below linear's error on this mild bending
    u_full, _ = solve_static(setup.body.elastic_body(), setup.forces())
    for c in choice.candidates.values():
        assert c.converged and relative_l2(c.u, u_full) < 0.1, c.name
    d = choice.as_dict()
    assert d["chosen"] == choice.name and set(d["candidates"]["family"]) >= {"estimate"}
    # the force-rotated fixed point, solved once for both nets: the simulator's own
    from nnwarp.sim.registry import build

    a, _ = build("nnwarp", setup).rotated_fixed_point(setup.forces())
    assert np.linalg.norm(choice.rotated - a) <= 1e-8 * np.linalg.norm(a)


def test_other_criteria_and_bad_ones(tee):
    setup, _ = tee
    by_energy = choose_static(setup, criterion="potential")
    energies = {k: c.potential for k, c in by_energy.candidates.items()}
    assert by_energy.name == min(energies, key=energies.get)
    assert np.isfinite(list(energies.values())).all()
    with pytest.raises(ParameterError, match="criterion"):
        choose_static(setup, criterion="luck")
