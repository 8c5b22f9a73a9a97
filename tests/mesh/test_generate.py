"""Generated beams: valid, connected, closed boundary, right volumes."""

import numpy as np
import pytest
import scipy.sparse.csgraph as csgraph
from hypothesis import given, settings
from hypothesis import strategies as st

from nnwarp.errors import ParameterError
from nnwarp.mesh.generate import (
    BEAM_KINDS,
    beam_shape,
    beam_shape_domains,
    box_beam,
    box_union,
    voxel_mesh,
)
from nnwarp.mesh.tetmesh import TET_FACES


def _boundary_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    return np.unique(e, axis=0, return_counts=True)


def test_box_beam_default_is_authors_training_box() -> None:
    m = box_beam()
    assert m.n_nodes == 19 * 4 * 4 and m.n_tets == 6 * 18 * 3 * 3
    assert np.allclose(m.X.min(axis=0), [-3, -0.5, -0.5])
    assert np.allclose(m.X.max(axis=0), [3, 0.5, 0.5])


@pytest.mark.parametrize(
    ("size", "resolution", "center"),
    [((6, 1, 1), (18, 3, 3), (0, 0, 0)), ((2.0, 0.3, 0.7), (5, 2, 3), (1.0, -2.0, 0.5))],
)
def test_box_volume_is_size_product(size, resolution, center) -> None:
    m = box_beam(size=size, resolution=resolution, center=center)
    assert m.volume == pytest.approx(np.prod(size), rel=1e-12)
    assert np.allclose(0.5 * (m.X.min(axis=0) + m.X.max(axis=0)), center)


def test_box_boundary_closed_euler_2() -> None:
    m = box_beam(resolution=(6, 2, 3))
    f = m.boundary_faces
    edges, counts = _boundary_edges(f)
    assert (counts == 2).all()
    assert len(m.boundary_nodes) - len(edges) + len(f) == 2
    # Every cell face on the boundary is cut into 2 triangles.
    assert len(f) == 2 * 2 * (6 * 2 + 6 * 3 + 2 * 3)


@pytest.mark.parametrize("kind", BEAM_KINDS)
def test_beam_shapes_valid(kind: str) -> None:
    m = beam_shape(kind)
    assert (m.volumes > 0).all()
    n_comp, _ = csgraph.connected_components(m.adjacency, directed=False)
    assert n_comp == 1
    f = m.boundary_faces
    edges, counts = _boundary_edges(f)
    assert (counts == 2).all()
    assert len(m.boundary_nodes) - len(edges) + len(f) == 2  # genus 0
    # The anchor end is the face at min x, untouched by the shape maps.
    anchor = np.isclose(m.X[:, 0], -3.0)
    assert anchor.sum() == 16
    assert np.allclose(m.X[anchor, 1:].min(axis=0), -0.5)
    assert m.X[:, 0].min() == pytest.approx(-3.0)


def test_shape_volumes() -> None:
    assert beam_shape("T").volume == pytest.approx(6 + 2 * 2 * 1 * 1 + 0, rel=1e-12)
    assert beam_shape("L").volume == pytest.approx(6 + 2, rel=1e-12)
    assert beam_shape("cross").volume == pytest.approx(10, rel=1e-12)
    assert beam_shape("Y").volume == pytest.approx(10, rel=1e-12)  # shear keeps volume
    assert beam_shape("arrow").volume == pytest.approx(10, rel=1e-12)
    # Cross-section scale s(t) = 1 - t/2: 6 * integral of s^2 = 3.5 (exact on the grid).
    assert beam_shape("tapered", taper=0.5).volume == pytest.approx(3.5, rel=1e-12)
    # A twist and a bend change the volume only by discretization error.
    assert beam_shape("twisted").volume == pytest.approx(6.0, rel=5e-3)
    assert beam_shape("bent").volume == pytest.approx(6.0, rel=5e-3)


def test_bent_end_points_along_y() -> None:
    m = beam_shape("bent", bend=np.pi / 2)
    radius = 6 / (np.pi / 2)
    # After a quarter turn the tip face lies in the plane y = R, facing +y.
    assert m.X[:, 1].max() == pytest.approx(radius, rel=1e-12)
    assert m.X[:, 0].max() == pytest.approx(-3 + radius + 0.5, rel=1e-12)
    assert np.isclose(m.X[:, 1], radius).sum() == 16


def test_twisted_tip_rotated() -> None:
    m = beam_shape("twisted", twist=np.pi / 4)
    tip = np.isclose(m.X[:, 0], 3.0)
    r = np.linalg.norm(m.X[tip, 1:], axis=1)
    assert r.max() == pytest.approx(np.sqrt(0.5))
    assert np.abs(m.X[tip, 1]).max() == pytest.approx(np.sqrt(0.5))  # corner on an axis


@pytest.mark.parametrize(
    ("kind", "kwargs"),
    [
        ("star", {}),
        ("tapered", {"taper": 0.0}),
        ("bent", {"bend": 7.0}),
        ("Y", {"y_angle": 2.0}),
        ("arrow", {"y_angle": -0.1}),
        ("arrow", {"y_angle": 1.5}),  # arms swept behind the anchor end
        ("box", {"resolution": (0, 3, 3)}),
        ("box", {"size": (6, -1, 1)}),
    ],
)
def test_bad_parameters(kind: str, kwargs: dict) -> None:
    with pytest.raises(ParameterError):
        beam_shape(kind, **kwargs)


def test_box_union_and_voxels_agree() -> None:
    a = box_union([((0, 0, 0), (3, 1, 1)), ((1, -1, 0), (2, 2, 1))], (1.0, 1.0, 1.0))
    occ = np.zeros((3, 3, 1), dtype=bool)
    occ[:, 1] = True
    occ[1, :] = True
    b = voxel_mesh(occ, origin=(0, -1, 0))
    assert a.n_tets == b.n_tets == 6 * 5
    assert np.array_equal(a.X, b.X) and np.array_equal(a.tets, b.tets)


@settings(max_examples=15, deadline=None)
@given(
    res=st.tuples(st.integers(1, 4), st.integers(1, 3), st.integers(1, 3)),
    size=st.tuples(*[st.floats(0.1, 10.0)] * 3),
)
def test_box_beam_property(res, size) -> None:
    m = box_beam(size=size, resolution=res)
    assert m.n_tets == 6 * np.prod(res)
    assert (m.volumes > 0).all()
    assert m.volume == pytest.approx(np.prod(size), rel=1e-9)
    _, counts = _boundary_edges(m.boundary_faces)
    assert (counts == 2).all()


def test_arrow_is_the_mirror_of_y() -> None:
    t, y, a = beam_shape("T"), beam_shape("Y"), beam_shape("arrow")
    assert np.array_equal(a.tets, t.tets) and np.array_equal(y.tets, t.tets)
    # Y shifts x by +tan(angle) (|y| - 1/2)^+, the arrow by the same amount backward.
    assert np.allclose(a.X[:, 0] + y.X[:, 0], 2 * t.X[:, 0])
    assert np.array_equal(a.X[:, 1:], t.X[:, 1:])
    tip = np.isclose(a.X[:, 1], 2.5)  # the +y arm's end face, swept back by 2
    assert a.X[tip, 0].min() == pytest.approx(0.0) and a.X[tip, 0].max() == pytest.approx(1.0)
    assert a.X[:, 0].max() == pytest.approx(3.0)


def _pieces(tets: np.ndarray) -> int:
    """Number of face-connected pieces of a tet set."""
    faces = np.sort(tets[:, TET_FACES].reshape(-1, 3), axis=1)
    _, inv = np.unique(faces, axis=0, return_inverse=True)
    inv = inv.ravel()
    order = np.argsort(inv, kind="stable")
    pair = np.flatnonzero(inv[order][1:] == inv[order][:-1])
    a, b = order[pair] // 4, order[pair + 1] // 4
    g = np.zeros((len(tets), len(tets)), dtype=bool)
    g[a, b] = g[b, a] = True
    return csgraph.connected_components(g, directed=False)[0]


@pytest.mark.parametrize(
    ("kind", "counts"),
    [
        ("box", [972]),
        ("bent", [972]),
        ("T", [972, 324, 324]),
        ("Y", [972, 324, 324]),
        ("arrow", [972, 324, 324]),
        ("L", [972, 324]),
        ("cross", [540, 432, 324, 324]),
    ],
)
def test_beam_shape_domains(kind: str, counts: list[int]) -> None:
    mesh = beam_shape(kind)
    labels = beam_shape_domains(kind)
    assert labels.dtype == np.int64 and labels.shape == (mesh.n_tets,)
    assert np.bincount(labels).tolist() == counts
    for k in range(len(counts)):
        assert _pieces(mesh.tets[labels == k]) == 1
    # Arms by side: -y arm below the stem, +y arm above it (reference y is unmapped).
    ref = beam_shape("T") if kind in ("Y", "arrow") else mesh
    c = ref.X[mesh.tets].mean(axis=1)
    if kind in ("T", "Y", "arrow", "cross"):
        arm = len(counts) - 2
        assert (c[labels == arm, 1] < -0.5).all() and (c[labels == arm + 1, 1] > 0.5).all()
        assert (np.abs(c[labels < arm, 1]) < 0.5).all()
    if kind == "cross":  # lower stem from the anchor through the junction (x < 1/3)
        assert c[labels == 0, 0].max() < 1 / 3 < c[labels == 1, 0].min()


def test_beam_shape_domains_follow_arguments() -> None:
    labels = beam_shape_domains("L", resolution=(6, 2, 2), size=(3.0, 1.0, 1.0), arm_length=1.5)
    mesh = beam_shape("L", resolution=(6, 2, 2), size=(3.0, 1.0, 1.0), arm_length=1.5)
    # Cells of 0.5: stem 6*2*2, arm 2 (x) * 3 (y) * 2 (z) cells, six tets each.
    assert np.bincount(labels).tolist() == [6 * 24, 6 * 12] and len(labels) == mesh.n_tets
    with pytest.raises(ParameterError, match="domain 1 of the cross shape is empty"):
        beam_shape_domains("cross", resolution=(3, 3, 3), size=(1.0, 1.0, 1.0))
    with pytest.raises(ParameterError, match="unknown beam kind"):
        beam_shape_domains("star")


def _face_counts(tets: np.ndarray) -> np.ndarray:
    faces = np.sort(tets[:, [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]].reshape(-1, 3), axis=1)
    return np.unique(faces, axis=0, return_counts=True)[1]


@pytest.mark.parametrize("kind", ["box", "T", "twisted"])
def test_mirrored_split_is_a_conforming_positive_mesh(kind: str) -> None:
    """Every face of the mirrored split is shared by at most two tets, the boundary is
    the Kuhn split's (as many boundary faces), and every tet is positive."""
    kuhn = beam_shape(kind, resolution=(8, 4, 4))
    mirrored = beam_shape(kind, resolution=(8, 4, 4), split="mirrored")
    assert (mirrored.volumes > 0).all() and mirrored.volume == pytest.approx(kuhn.volume)
    counts = _face_counts(mirrored.tets)
    assert counts.max() == 2
    assert (counts == 1).sum() == (_face_counts(kuhn.tets) == 1).sum()
    with pytest.raises(ParameterError, match="unknown split"):
        beam_shape(kind, resolution=(8, 4, 4), split="diagonal")


def test_mirrored_beam_is_symmetric_and_does_not_drift_sideways() -> None:
    """Mirrored, the training beam is its own mirror image about z = 0, so gravity moves
    it only symmetrically (mean u_z 0); the uniform Kuhn split couples bending to a
    sideways drift."""
    from nnwarp.mesh.load import beam_like
    from nnwarp.sim.registry import build
    from nnwarp.sim.setup import Body, Setup

    drift = {}
    for split in ("kuhn", "mirrored"):
        mesh, anchors = beam_like("box", (12, 2, 2), split)
        setup = Setup(Body(mesh, anchors, young=1e4))
        u = build("linear", setup).equilibrium(setup.forces())[0]
        drift[split] = abs(float(u[:, 2].mean())) / float(np.abs(u).max())
        if split == "mirrored":
            reflected = {tuple(np.round(x * [1, 1, -1], 9)) for x in mesh.X[mesh.tets].mean(1)}
            assert reflected == {tuple(np.round(x, 9)) for x in mesh.X[mesh.tets].mean(1)}
    assert drift["mirrored"] < 1e-10 and drift["kuhn"] > 1e-3


def test_a_twist_the_mesh_cannot_follow_is_refused() -> None:
    """36 pi over 18 cells turns each layer by a whole turn: the straight box came back
    node for node; 1000 rad lost 15 % of the volume. A layer may turn by pi/4 at most."""
    import numpy as np
    import pytest

    from nnwarp.errors import ParameterError

    with pytest.raises(ParameterError, match=r"twist 113\.097 rad over 18 cells .* >= 144"):
        beam_shape("twisted", twist=36 * np.pi)
    with pytest.raises(ParameterError, match="twist -1000 rad"):
        beam_shape("twisted", twist=-1000.0)
    twisted = beam_shape("twisted", resolution=(4, 2, 2), twist=np.pi)  # pi/4 a layer
    assert twisted.volume == pytest.approx(6.0, rel=0.15)


def test_a_long_arm_is_refused_by_the_cell_cap_not_a_memory_error() -> None:
    """arm_length 2e5 asked for 10.8 million cells past the stem's check of the cap and
    ended in numpy's MemoryError (tens of GB without a limit)."""
    import pytest

    from nnwarp.errors import ParameterError
    from nnwarp.mesh.generate import MAX_CELLS, box_union

    for kind in ("L", "T"):
        with pytest.raises(ParameterError, match="at most 2,000,000 cells are generated"):
            beam_shape(kind, arm_length=2e5)
    side = int(round(MAX_CELLS ** (1 / 3))) + 2
    with pytest.raises(ParameterError, match="at most 2,000,000 cells"):
        box_union([((0, 0, 0), (side, side, side))], (1.0, 1.0, 1.0))


@pytest.mark.parametrize(
    ("kind", "knob", "value"), [("tapered", "taper", 1e9), ("Y", "y_angle", 1.5707963)]
)
def test_a_map_that_flattens_a_tet_names_its_parameter(kind, knob, value) -> None:
    """An extreme taper or y_angle passed the inversion check and failed in TetMesh with a
    message naming neither."""
    from nnwarp.errors import MeshError

    with pytest.raises(MeshError, match=f"the {kind} map flattens a tet .* milder {knob}"):
        beam_shape(kind, **{knob: value})
