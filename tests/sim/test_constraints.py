"""Per-component constraints: fixed DOFs in the assembler, the body and every method."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from nnwarp.errors import ParameterError
from nnwarp.fem.assembly import Assembler, ElasticBody
from nnwarp.fem.loads import PointForces, Traction
from nnwarp.fem.materials import LinearElastic
from nnwarp.mesh.anchors import component_dofs, constraint_nodes
from nnwarp.mesh.generate import box_beam
from nnwarp.scene import Scene
from nnwarp.sim.registry import build
from nnwarp.sim.residual import setup_check
from nnwarp.sim.setup import Body, Setup

E, NU, SIGMA = 1e4, 0.3, 2.0


def bar_setup(material: str = "linear") -> tuple[Setup, np.ndarray]:
    """A 3 x 1 x 1 bar on three symmetry planes, pulled by a traction on x = 3."""
    mesh = box_beam((3.0, 1.0, 1.0), (6, 2, 2), center=(1.5, 0.5, 0.5))
    dofs = np.concatenate(
        [
            component_dofs(constraint_nodes(mesh, "x < 1e-9"), "x"),
            component_dofs(constraint_nodes(mesh, "y < 1e-9"), "y"),
            component_dofs(constraint_nodes(mesh, "z < 1e-9"), "z"),
        ]
    )
    body = Body(mesh, np.zeros(0, dtype=np.int64), material, E, NU, fixed_dofs=dofs)
    return Setup(body, loads=(Traction("x > 2.999", (SIGMA, 0.0, 0.0)),)), dofs


def test_partial_assembly_matches_the_sliced_whole_node_matrix() -> None:
    mesh = box_beam((2.0, 1.0, 1.0), (3, 2, 2))
    anchors = np.array([0, 1, 2])
    dofs = np.array([3 * 5 + 0, 3 * 7 + 2, 3 * 7 + 1, 3 * 9 + 0, 3 * 9 + 1, 3 * 9 + 2])
    material = LinearElastic.from_young_poisson(E, NU)
    whole = ElasticBody(mesh, material, anchors)
    part = ElasticBody(mesh, material, anchors, fixed_dofs=dofs)
    assert part.anchors.tolist() == [0, 1, 2, 9]  # node 9 is fixed in x, y and z
    assert part.partial_dofs.tolist() == [15, 22, 23]
    keep = ~np.isin(whole.assembler.free_dofs, dofs)
    K = whole.stiffness().toarray()[keep][:, keep]
    np.testing.assert_allclose(part.stiffness().toarray(), K, rtol=0, atol=1e-9)
    M = whole.mass_matrix(lumped=False).toarray()[keep][:, keep]
    np.testing.assert_allclose(part.mass_matrix(lumped=False).toarray(), M, atol=1e-12)
    asm = part.assembler
    assert np.setdiff1d(np.arange(3 * mesh.n_nodes), asm.free_dofs).tolist() == (
        asm.fixed_dofs.tolist()
    )
    C = asm.linear_combination([(1.0, part.stiffness()), (2.0, part.mass_matrix())])
    assert C.nnz == asm.nnz


def test_whole_node_anchors_are_unchanged() -> None:
    mesh = box_beam((2.0, 1.0, 1.0), (3, 2, 2))
    a = Assembler(mesh, np.array([0, 4]))
    b = Assembler(mesh, None, component_dofs(np.array([0, 4]), "xyz"))
    assert np.array_equal(a.free_dofs, b.free_dofs)
    assert np.array_equal(a._slot, b._slot) and b.partial_dofs.size == 0


@pytest.mark.parametrize("method", ["linear", "full", "corotational", "modal", "rotation-strain"])
def test_patch_test_uniform_stretch(method: str) -> None:
    """Symmetry planes and an end traction give the exact uniform stretch."""
    setup, dofs = bar_setup()
    X = setup.mesh.X
    f = setup.forces()
    np.testing.assert_allclose(f.sum(axis=0), [SIGMA * 1.0, 0.0, 0.0], atol=1e-12)
    u, ok = build(method, setup).equilibrium(f)
    eps = SIGMA / E
    exact = np.stack([eps * X[:, 0], -NU * eps * X[:, 1], -NU * eps * X[:, 2]], axis=1)
    tol = 1e-9 if method in ("linear", "modal", "rotation-strain") else 5e-3
    assert ok
    np.testing.assert_allclose(u, exact, atol=tol * np.abs(exact).max())
    assert np.all(u.reshape(-1)[dofs] == 0.0)  # fixed components stay exactly 0
    if method == "linear":
        check = setup_check(setup).static(u, f)
        assert check.relative < 1e-3  # the linear material is the body's own


def test_dynamics_keep_fixed_components_zero() -> None:
    setup, dofs = bar_setup()
    sim = build("corotational", setup)
    state = sim.init_state()
    for _ in range(3):
        state = sim.step(state, setup.forces())
    assert np.all(state.u.reshape(-1)[dofs] == 0.0)
    assert np.abs(state.u).max() > 0


def test_nnwarp_refuses_a_body_without_whole_anchors() -> None:
    mesh = box_beam((3.0, 1.0, 1.0), (6, 2, 2), center=(1.5, 0.5, 0.5))
    dofs = component_dofs(constraint_nodes(mesh, "x < 1e-9"), "xy")
    setup = Setup(Body(mesh, np.zeros(0, dtype=np.int64), fixed_dofs=dofs))
    with pytest.raises(ParameterError, match="per-component constraints"):
        build("nnwarp", setup)


def test_nnwarp_keeps_partial_dofs_zero() -> None:
    mesh = box_beam((3.0, 1.0, 1.0), (6, 2, 2), center=(1.5, 0.5, 0.5))
    anchors = constraint_nodes(mesh, "x < 1e-9")
    dofs = component_dofs(constraint_nodes(mesh, "z < 1e-9"), "z")
    body = Body(mesh, anchors, fixed_dofs=dofs)
    setup = Setup(body)
    u, _ = build("nnwarp", setup).equilibrium(setup.forces())
    assert np.all(u.reshape(-1)[body.fixed_dofs] == 0.0) and np.all(u[anchors] == 0.0)


def test_bad_constraints_are_named() -> None:
    mesh = box_beam((2.0, 1.0, 1.0), (3, 2, 2))
    with pytest.raises(ParameterError, match="component"):
        component_dofs(np.array([0]), "xw")
    with pytest.raises(ParameterError, match="selects no node"):
        constraint_nodes(mesh, "x > 99")
    with pytest.raises(ParameterError, match="fixed DOF"):
        Body(mesh, np.array([0]), fixed_dofs=np.array([3 * mesh.n_nodes]))
    with pytest.raises(ParameterError, match="every node is anchored"):
        Assembler(mesh, None, np.arange(3 * mesh.n_nodes))


def test_an_anchor_file_outside_scenes_is_read_per_dof(tmp_path) -> None:  # noqa: ANN001
    """`load_constrained` (what `nnwarp compare` reads) keeps a DOF file's partially
    listed nodes per component; `load_mesh` anchors them whole, with a warning."""
    from nnwarp.evaluate.compare import CompareConfig
    from nnwarp.mesh.io import write_mesh
    from nnwarp.mesh.load import load_constrained, load_mesh

    mesh = box_beam((2.0, 1.0, 1.0), (3, 2, 2))
    base = tmp_path / "bar.vtu"
    write_mesh(mesh, base)
    (tmp_path / "bar.vtu.constraint.txt").write_text("5\n0\n1\n2\n5\n7\n")  # node 0 whole
    read, anchors, dofs = load_constrained(str(base))
    assert anchors.tolist() == [0] and dofs.tolist() == [5, 7]
    body = CompareConfig(fixed_dofs=tuple(dofs)).setup(read, anchors).body
    assert body.anchors.tolist() == [0] and body.fixed_dofs.tolist() == [5, 7]
    with pytest.warns(UserWarning, match="only some of their 3 DOFs"):
        assert load_mesh(str(base))[1].tolist() == [0, 1, 2]


def test_a_load_on_fixed_dofs_only_is_reported() -> None:
    """A point force on anchored nodes moves nothing: said, not silently dropped."""
    mesh = box_beam(size=(6.0, 1.0, 1.0), resolution=(6, 1, 1))
    end = np.flatnonzero(mesh.X[:, 0] >= mesh.X[:, 0].max() - 1e-9)
    body = Body(mesh, end)
    on_anchor = Setup(body, loads=(PointForces(end[:1], np.array([0.0, 0.0, -1.0])),))
    with pytest.warns(UserWarning, match="acts on fixed DOFs only"):
        assert np.any(on_anchor.forces())
    free = Setup(body, loads=(PointForces(np.array([0]), np.array([0.0, 0.0, -1.0])),))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        free.forces()


def test_a_displacement_in_a_component_not_held_is_refused() -> None:
    table = {"where": "x < -2.99", "displacement": [0.0, 0.0, 0.1], "components": "x"}
    with pytest.raises(ParameterError, match="displacement moves z, which components = 'x'"):
        Scene.from_dict({"constraints": [table]})
    assert Scene.from_dict({"constraints": [{**table, "components": "xz"}]}).constraints
