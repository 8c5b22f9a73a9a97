"""Several bodies in one scene: a soft beam sagging onto a stiffer one below it stays
outside it, presses it down and comes to rest; onto a pad wider than itself it rests in
its plane and NNWarp stays within 10 % of full FEM; the stacked state; bad [[bodies]]."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from nnwarp.contact.bodies import MultiBodySimulator, combined_mesh, surface_distance
from nnwarp.errors import ParameterError
from nnwarp.scene import Scene, build_simulator, run_scene
from nnwarp.sim.run import run_simulation

LENGTH = 6.0  # the generated beam spans x in [-3, 3]


def _scene(method: str = "linear", **extra) -> dict:
    return {
        "mesh": {"generator": "beam", "resolution": [12, 2, 2]},
        "method": {"name": method},
        "bodies": [
            {"name": "upper", "mesh": {"anchors": "x > 2.9"}, "material": {"young": 2e3}},
            {
                "name": "lower",
                "offset": [0.0, -1.6, 0.0],
                "mesh": {"anchors": "x < -2.9"},
                "material": {"young": 2e4},
            },
        ],
        **extra,
    }


@pytest.mark.parametrize("method", ["linear", "nnwarp"])
def test_a_soft_beam_sags_onto_a_stiffer_one_and_both_come_to_rest(method):
    built = build_simulator(Scene.from_dict(_scene(method)))
    sim = built.simulator
    assert isinstance(sim, MultiBodySimulator)
    n_up = built.bodies[0].mesh.n_nodes
    depth: list[float] = []
    r = run_simulation(
        sim, built.forces, 300, after_step=lambda k, b, n, f: depth.append(sim.penetration(n))
    )
    assert max(depth) <= 0.01 * LENGTH  # the 1 % of the model size
    assert sim.contact_steps > 200 and sim.max_depth > 0.02  # they did collide
    x = built.mesh.X + r.state.u
    # the upper beam rests on the lower one: its tip far above its free sag (< -3.7)
    assert x[:n_up, 1].min() > -1.35
    # the lower one carries it: pressed below its own sag (-2.58 to -2.60 alone) by 1.7-1.9
    # mm (the upper tip lies on it near its anchor; the node projection's push, which
    # left both bodies loaded, gave 5 mm and more)
    alone = Scene.from_dict({**_scene(method), "bodies": [_scene()["bodies"][1]]})
    b = build_simulator(alone)
    free = run_simulation(b.simulator, b.forces, 300)
    assert x[n_up:, 1].min() < (b.mesh.X + free.state.u)[:, 1].min() - 0.001
    assert r.kinetic_energy[-1] < 1e-5 * r.kinetic_energy.max()


def test_stacked_state_splits_back_and_the_combined_mesh_keeps_each_body():
    built = build_simulator(Scene.from_dict(_scene()))
    sim = built.simulator
    s = sim.init_state()
    parts = sim.split(s)
    assert [p.u.shape for p in parts] == [(b.mesh.n_nodes, 3) for b in built.bodies]
    np.testing.assert_array_equal(sim.stack(parts).u, s.u)
    mesh = combined_mesh([b.mesh for b in built.bodies])
    assert mesh.n_nodes == sum(b.mesh.n_nodes for b in built.bodies)
    assert np.isclose(mesh.volumes.sum(), 2 * LENGTH * 1.0 * 1.0)
    # the lower body is placed by its offset and anchored at its -x end, in the world
    lower = built.bodies[1]
    assert np.isclose(lower.mesh.X[:, 1].max(), -1.1)
    assert np.all(lower.mesh.X[lower.anchors, 0] < -2.9)


@pytest.mark.parametrize("density", [0.0, -1.0, float("nan")])
def test_one_collider_is_a_list_of_one_and_a_bad_density_is_refused(density):
    from nnwarp.contact.colliders import Plane

    sims = [p.sim for p in build_simulator(Scene.from_dict(_scene())).simulator.parts]
    plane = Plane([0.0, -3.0, 0.0], [0.0, 1.0, 0.0])
    assert MultiBodySimulator(sims, [1.0, 1.0], plane).colliders == (plane,)
    with pytest.raises(ParameterError, match="lower: density must be a finite number > 0"):
        MultiBodySimulator(sims, [1.0, density], names=["upper", "lower"])


def test_surface_distance_of_a_box_is_exact_with_barycentric_closest_points():
    built = build_simulator(Scene.from_dict(_scene()))
    upper = built.bodies[0].mesh
    faces = np.asarray(upper.boundary_faces)
    p = np.array([[0.0, 0.4, 0.0], [0.0, 0.7, 0.1], [2.0, 0.0, 0.45]])
    d, n, face, w = surface_distance(p, upper.X, faces)
    np.testing.assert_allclose(d, [-0.1, 0.2, -0.05], atol=1e-12)
    np.testing.assert_allclose(n[:2], [[0, 1, 0], [0, 1, 0]], atol=1e-12)
    closest = np.einsum("ck,ckj->cj", w, upper.X[faces[face]])
    np.testing.assert_allclose(closest, p - d[:, None] * n, atol=1e-12)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"bodies": {"a": 1}}, "bodies must be [[bodies]] tables"),
        ({"bodies": [{"name": "a", "mass": 1}]}, "[[bodies]] #1 (a) unknown key 'mass'"),
        ({"bodies": [{"name": "a"}, {"name": "a"}]}, "[[bodies]] #2 name 'a' is already"),
        ({"bodies": [{"offset": [0, 1]}]}, "[[bodies]] #1 (body1) offset must be a list of 3"),
        ({"bodies": [{"mesh": 3}]}, "[[bodies]] #1 (body1) mesh must be a table"),
        (
            {"bodies": [{"material": {"young": -1}}]},
            "[[bodies]] #1 (body1) [material] young must be positive",
        ),
        (
            {"bodies": [{"mesh": {"resolution": [0, 1, 1]}}]},
            "[[bodies]] #1 (body1) [mesh] resolution must be positive",
        ),
        ({"bodies": [{"friction": -0.5}]}, "[[bodies]] #1 (body1) friction must be >= 0"),
        (
            {"bodies": [{}], "constraints": [{"where": "x > 2.9"}]},
            "[[constraints]] cannot be used with [[bodies]]",
        ),
        (
            {"method": {"max_residual": 0.1, "on_residual": "refine"}, "bodies": [{}]},
            "[method] on_residual = 'refine' cannot be used with [[bodies]]",
        ),
    ],
)
def test_bad_bodies_name_the_table_and_the_key(change, message):
    with pytest.raises(ParameterError) as err:
        Scene.from_dict({**_scene(), **change})
    assert message in str(err.value)


@pytest.mark.parametrize("offset", [[0.0, -0.8, 0.0], None])
def test_bodies_that_overlap_at_rest_are_refused(offset):
    """Also two bodies in the same place (no offset: their surface nodes lie on each
    other's surface, so only the interior check sees it)."""
    data = _scene()
    data["bodies"][1]["offset"] = offset
    if offset is None:
        data["bodies"][1].pop("offset")
    with warnings.catch_warnings():  # no internal "duplicate nodes" warning before it
        warnings.simplefilter("error")
        with pytest.raises(ParameterError, match=r"\[\[bodies\]\] offset: the bodies overlap"):
            build_simulator(Scene.from_dict(data))


def test_a_body_anchor_predicate_is_taken_after_its_offset():
    """It was also evaluated on the unmoved mesh first, where it could select nothing."""
    data = _scene()
    data["bodies"][1]["mesh"]["anchors"] = "y < -2.0"  # the lower body's bottom face
    built = build_simulator(Scene.from_dict(data))
    lower = built.bodies[1].mesh
    assert lower.name == "lower" and np.all(lower.X[built.bodies[1].anchors, 1] < -2.0)


def test_a_body_takes_only_the_scene_mesh_keys_that_apply_to_its_generator():
    """A quarter-annulus body inherited the scene's split = "mirrored" and was refused
    ("split belongs to a generated beam"); a beam body the scene's annulus radii."""
    ring = {"name": "ring", "offset": [0.0, -4.0, 0.0]}
    ring["mesh"] = {"generator": "quarter-annulus", "resolution": [2, 3, 1], "anchors": "x < 1e-9"}
    data = _scene()
    data["mesh"]["split"] = "mirrored"
    data["bodies"].append(ring)
    scene = Scene.from_dict(data)
    assert [b.mesh.split for b in scene.bodies] == ["mirrored", "mirrored", "kuhn"]
    assert Scene.from_dict(scene.to_dict()) == scene  # (command-line overrides round-trip)
    annulus = {"generator": "quarter-annulus", "resolution": [2, 3, 1], "radii": [1.0, 1.5]}
    beam = {"name": "beam", "offset": [0.0, -4.0, 0.0]}
    beam["mesh"] = {"generator": "beam", "resolution": [6, 1, 1], "anchors": "x > 2.9"}
    data = {"mesh": annulus, "bodies": [{"mesh": {"anchors": "x < 1e-9"}}, beam]}
    first, second = Scene.from_dict(data).bodies
    assert first.mesh.radii == (1.0, 1.5) and second.mesh.radii == (1.0, 2.0)
    ring["mesh"]["split"] = "mirrored"  # its own split is still refused
    with pytest.raises(ParameterError, match=r"\[\[bodies\]\] #3 \(ring\) \[mesh\] split belongs"):
        Scene.from_dict({**_scene(), "bodies": [*_scene()["bodies"], ring]})


def test_nnwarp_on_a_body_without_anchors_is_refused_naming_the_body_and_the_key():
    """It was "ring: the anchor set is empty", from inside NNWarp's features."""
    ring = {"name": "ring", "offset": [0.0, -4.0, 0.0]}
    ring["mesh"] = {"generator": "quarter-annulus", "resolution": [2, 3, 1]}
    data = _scene("nnwarp")
    data["bodies"].append(ring)
    with pytest.raises(ParameterError) as err:
        build_simulator(Scene.from_dict(data, Path("two.toml")))
    assert str(err.value).startswith(
        "two.toml: [[bodies]] #3 (ring): [mesh] anchors: NNWarp's features (method 'nnwarp')"
    ), err.value


@pytest.mark.parametrize("option", ["mesh", "anchors"])
def test_mesh_options_are_refused_with_bodies(option, tmp_path, capsys):
    """``simulate beam_on_beam.toml --mesh T`` (or ``--anchors``) ran and ignored it."""
    from nnwarp.cli import main

    scene = SLAB.with_name("beam_on_beam.toml")
    value = "T" if option == "mesh" else "x > 2.9"
    with pytest.raises(ParameterError, match=rf"\[\[bodies\]\]: --{option} cannot set"):
        Scene.from_toml(scene).with_overrides(**{option: value})
    args = ["simulate", str(scene), "--frames", "2", f"--{option}", value, "--out", str(tmp_path)]
    assert main([*args, "--quiet"]) == 2
    assert f"--{option} cannot set every body's" in capsys.readouterr().err


@pytest.mark.parametrize("key", ["max_residual", "on_residual"])
def test_a_bodys_own_residual_threshold_is_refused_for_the_scenes(key):
    """``[bodies.method] max_residual = 1e-6, on_residual = "stop"`` was taken and
    ignored: the run wrote its 5 frames, residuals 6.5e-5 to 1.4e-2, and exit 0 (the
    scene's [method] threshold stops it at frame 0)."""
    own = {"max_residual": 1e-6, "on_residual": "stop"}
    data = _scene()
    data["bodies"][0]["method"] = {key: own[key]}
    with pytest.raises(ParameterError) as err:
        Scene.from_dict(data)
    message = str(err.value)
    assert message.startswith(f"[[bodies]] #1 (upper) [method] {key}: the physics check's")
    assert "set it in the scene's [method], not in [bodies.method]" in message
    # the scene's threshold is every body's, and comes back through the command line
    scene = Scene.from_dict({**_scene(), "method": {"name": "linear", **own}})
    again = scene.with_overrides(max_residual=1e-3)
    assert again.method.max_residual == 1e-3 and again.method.on_residual == "stop"
    assert Scene.from_dict(scene.to_dict()) == scene


def test_a_two_body_scene_runs_writes_one_series_and_round_trips(tmp_path):
    scene = Scene.from_dict(_scene(output={"folder": str(tmp_path), "frames": 5}))
    assert Scene.from_dict(scene.to_dict()) == scene
    stiff = scene.with_overrides(young=3e4)
    assert {b.material.young for b in stiff.bodies} == {3e4}
    result = run_scene(scene, progress=False)
    assert result.frames == 5 and result.stopped is None and len(result.residuals) == 5
    assert result.pvd.is_file()


def test_a_two_body_nnwarp_frame_carries_each_bodys_linear_displacement(tmp_path):
    """As a single NNWarp body's frames do ("linear_displacement"); they lacked it."""
    import meshio

    scene = Scene.from_dict(_scene("nnwarp", output={"folder": str(tmp_path), "frames": 3}))
    result = run_scene(scene, progress=False)
    frame = meshio.read(sorted(tmp_path.glob("*.vtu"))[-1])
    built = build_simulator(scene)
    state = built.simulator.init_state()
    for _ in range(3):
        state = built.simulator.step(state, built.forces)
    linear = frame.point_data["linear_displacement"]
    parts = built.simulator.split(state)
    want = np.vstack([s.aux["u_linear"] for s in parts])
    assert result.frames == 3 and linear.shape == want.shape
    np.testing.assert_allclose(linear, want, rtol=0, atol=1e-12)
    assert np.abs(linear - frame.point_data["displacement"]).max() > 0  # not the warp


SLAB = Path(__file__).resolve().parents[2] / "examples" / "scenes" / "beam_on_slab.toml"


def _slab_run(method: str, frames: int):
    scene = Scene.from_toml(SLAB).with_overrides(method=method, resolution=[12, 2, 2])
    built = build_simulator(scene)
    sim = built.simulator
    depth: list[float] = []
    r = run_simulation(
        sim, built.forces, frames, after_step=lambda k, b, n, f: depth.append(sim.penetration(n))
    )
    return built, r, max(depth)


def test_the_beam_rests_on_the_pad_in_its_plane_and_dents_it():
    built, r, depth = _slab_run("linear", 150)
    n_beam = built.bodies[0].mesh.n_nodes
    X, u = built.mesh.X, r.state.u
    x = X + u
    assert depth <= 0.01 * LENGTH  # into the other body, after any step
    assert x[:n_beam, 1].min() > -1.35  # held on the pad's top (y = -1.3), not at -3.7
    # laterally stable: the beam stays between z = -0.5 and 0.5 (a sideways slide off a
    # support of its own width reached |z| 1.08 in full FEM, beam_on_beam.toml)
    assert np.abs(x[:n_beam, 2]).max() < 0.52
    top = n_beam + np.flatnonzero(np.isclose(X[n_beam:, 1], -1.3))
    under = top[(X[top, 0] < -2.4) & (np.abs(X[top, 2]) < 0.3)]  # under the beam's tip
    far = top[X[top, 0] > 0.2]  # the pad's end away from the beam
    # away from the beam the pad is pressed by its own weight only: rho g h^2 / (2 E) =
    # 6e-5 for h = 0.5, E = 2e4 (5.4e-5 measured); under the beam's tip by about the
    # tip's pressure over the pad's stiffness (some 20 N on 1 m^2: 0.5 mm): 0.28 mm (the
    # node projection's push, which left the pad loaded, dented it 5 mm and more)
    self_weight = 9.81 * 0.5**2 / (2 * 2e4)
    assert 0.5 * self_weight < -u[far, 1].mean() < 1.5 * self_weight
    assert u[under, 1].mean() < u[far, 1].mean() - 1e-4  # dented by the beam
    assert r.kinetic_energy[-1] < 1e-2 * r.kinetic_energy.max()  # settling (1.5 s)


def test_bodies_at_rest_stand_in_static_equilibrium_pressed_by_equal_and_opposite_forces():
    """The soft beam resting on a stiffer one (mid-span, away from its anchor): at rest
    each body's K u - f is zero but at its contact nodes, and the two bodies' contact
    forces are equal and opposite. The node projection left them off equilibrium at
    nodes away from the contact by 0.6 and 3.7 times the upper beam's weight."""
    scene = _scene("linear")
    scene["bodies"][1]["offset"] = [-2.0, -1.6, 0.0]  # its root at x = -5, its tip at 1
    scene["bodies"][1]["mesh"] = {"anchors": "x < -4.9"}
    built = build_simulator(Scene.from_dict(scene))
    sim = built.simulator
    r = run_simulation(sim, built.forces, 600)
    assert r.kinetic_energy[-1] < 1e-9
    weight = float(np.abs(built.forces[: built.bodies[0].mesh.n_nodes, 1]).sum())
    totals = []
    for p, s in zip(sim.parts, sim.split(r.state), strict=True):
        asm = p.sim.assembler
        residual = asm.expand(p.sim.K0 @ asm.restrict(s.u) - asm.restrict(built.forces[p.rows]))
        mine = sim.contact_nodes[
            (sim.contact_nodes >= p.rows.start) & (sim.contact_nodes < p.rows.stop)
        ]
        away = np.setdiff1d(np.arange(p.sim.mesh.n_nodes), mine - p.rows.start)
        assert np.abs(residual[away]).max() < 1e-6 * weight
        totals.append(residual.sum(axis=0))
    assert totals[0][1] > 0.1 * weight  # the lower beam carries part of the upper
    np.testing.assert_allclose(totals[0], -totals[1], atol=1e-5 * weight)


@pytest.mark.slow
def test_nnwarp_on_the_pad_is_within_10_percent_of_full_fem_with_the_same_contact():
    poses = {m: _slab_run(m, 300) for m in ("nnwarp", "full")}
    for _, _, depth in poses.values():
        assert depth <= 0.01 * LENGTH
    u, ref = poses["nnwarp"][1].state.u, poses["full"][1].state.u
    assert np.linalg.norm(u - ref) / np.linalg.norm(ref) <= 0.10


@pytest.mark.parametrize("method", ["linear", "nnwarp"])
def test_a_newmark_body_of_bodies_starts_as_it_does_alone(method):
    """`start_state` gives a `[[bodies]]` run under Newmark each body's consistent
    acceleration, as a body run alone gets: the bodies started from a0 = 0, and one
    body alone as the only entry of [[bodies]] was 4.8 % off its own run after 20
    frames (Newmark never damps an error of a0)."""
    from nnwarp.sim.run import start_state

    plain = {
        "mesh": {"generator": "beam", "resolution": [8, 2, 2], "anchors": "x > 2.9"},
        "material": {"young": 5e3},
        "method": {"name": method},
        "integrator": {"name": "newmark", "dt": 0.01, "rayleigh": [0.0, 0.0]},
    }
    alone = build_simulator(Scene.from_dict(plain))
    bodies = build_simulator(Scene.from_dict({**plain, "bodies": [{"name": "only"}]}))
    assert isinstance(bodies.simulator, MultiBodySimulator)
    a0 = start_state(alone.simulator, alone.forces).acc
    np.testing.assert_array_equal(start_state(bodies.simulator, bodies.forces).acc, a0)
    assert np.abs(a0).max() > 1.0  # gravity's, not 0
    ua = run_simulation(alone.simulator, alone.forces, 20).state.u
    ub = run_simulation(bodies.simulator, bodies.forces, 20).state.u
    np.testing.assert_allclose(ub, ua, rtol=0, atol=1e-12 * np.abs(ua).max())


def test_two_free_bodies_colliding_keep_their_momentum():
    """Each node-on-triangle correction carries no net momentum, but the triangle side
    alone was averaged over the constraints on a vertex: two free cubes of other meshes
    left a head-on collision with 3.2 x their momentum (4.0 -> 12.9) and 53 % more
    kinetic energy. Both sides of each constraint are summed now."""
    from nnwarp.mesh.generate import box_beam
    from nnwarp.sim.registry import build
    from nnwarp.sim.setup import Body, Setup, Stepping
    from nnwarp.sim.state import State

    def cube(center, cells):
        mesh = box_beam(size=(0.2, 0.2, 0.2), resolution=(cells,) * 3, center=center)
        body = Body(mesh, np.zeros(0, dtype=np.int64), "linear", 1e5, density=1000.0)
        return build("linear", Setup(body, Stepping(dt=0.002, rayleigh=(0.0, 0.0)), ())), mesh

    (a, mesh_a), (b, mesh_b) = cube((-0.11, 0.0, 0.0), 2), cube((0.11, 0.0, 0.0), 3)
    multi = MultiBodySimulator([a, b], [1000.0, 1000.0])
    state = multi.init_state()
    v = np.zeros_like(state.v)
    v[: mesh_a.n_nodes, 0], v[mesh_a.n_nodes :, 0] = 1.0, -0.5
    state = State(state.u, v, state.acc, state.time, state.aux)
    m = 1000.0 * np.concatenate([mesh_a.node_volumes, mesh_b.node_volumes])
    before = (m[:, None] * state.v).sum(axis=0)
    energy = 0.5 * float(np.sum(m[:, None] * state.v**2))
    for _ in range(80):
        state = multi.step(state, np.zeros_like(state.u))
    assert multi.max_depth > 0.0  # they met
    np.testing.assert_allclose((m[:, None] * state.v).sum(axis=0), before, atol=1e-9)
    assert 0.5 * float(np.sum(m[:, None] * state.v**2)) <= energy
