"""Moving frames: interface fits, rotation logs, frame kinematics, fictitious forces."""

import numpy as np
import pytest

from nnwarp.errors import ParameterError
from nnwarp.nn.rotation import rotations_from_curl
from nnwarp.sim.frames import (
    FrameMotion,
    fit_interface_frame,
    inertial_forces,
    polar_rotation,
    rotation_log,
)


def _rotation(w):
    return rotations_from_curl(np.asarray(w, dtype=float)[None])[0]


def test_polar_rotation_is_proper_and_recovers_rotation():
    rng = np.random.default_rng(0)
    R = _rotation(rng.normal(size=3))
    S = np.diag([1.3, 0.8, 1.1])
    Rp = polar_rotation(R @ S)
    assert np.allclose(Rp, R, atol=1e-12)
    # Rank-deficient (planar) input still gives a proper rotation.
    Rp = polar_rotation(R @ np.diag([1.0, 1.0, 0.0]))
    assert np.isclose(np.linalg.det(Rp), 1.0)
    assert np.allclose(Rp, R, atol=1e-12)


@pytest.mark.parametrize("planar", [False, True])
def test_fit_interface_frame_recovers_rigid_motion(planar):
    rng = np.random.default_rng(1)
    P = rng.normal(size=(12, 3))
    if planar:
        P[:, 2] = 0.3  # an interface patch is a flat set of faces
    R = _rotation([0.4, -0.9, 0.2])
    t = np.array([1.0, -2.0, 0.5])
    Q = P @ R.T + t
    Rf, p, q = fit_interface_frame(P, Q)
    assert np.allclose(Rf, R, atol=1e-10)
    assert np.allclose(q + (P - p) @ Rf.T, Q, atol=1e-10)


def test_fit_interface_frame_rejects_too_few_points():
    with pytest.raises(ParameterError, match="k >= 3"):
        fit_interface_frame(np.zeros((2, 3)), np.zeros((2, 3)))


def test_rotation_log_inverts_exp_also_near_zero_and_pi():
    rng = np.random.default_rng(2)
    axes = rng.normal(size=(40, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate(
        [[0.0, 1e-10, 1e-5], rng.uniform(0, 3.1, 34), [3.14, np.pi - 1e-7, 3.0]]
    )
    w = axes * angles[:, None]
    back = rotation_log(rotations_from_curl(w))
    assert np.allclose(back, w, atol=1e-6)
    assert np.allclose(back[:-3], w[:-3], atol=1e-10)


def test_frame_motion_of_uniform_spin_and_acceleration():
    dt, omega = 0.01, np.array([0.0, 0.0, 2.0])
    accel = np.array([0.0, -9.81, 0.0])
    motion = FrameMotion.at_rest(np.zeros((1, 3)))
    for k in range(1, 6):
        t = k * dt
        R = _rotation(omega * t)[None]
        origin = (0.5 * accel * t**2)[None]
        motion = motion.advanced(R, origin, dt)
    assert np.allclose(motion.omega[0], omega, atol=1e-10)
    assert np.allclose(motion.alpha[0], 0.0, atol=1e-8)
    assert np.allclose(motion.acceleration[0], accel, atol=1e-8)
    with pytest.raises(ParameterError, match="time step"):
        motion.advanced(motion.rotation, motion.origin, 0.0)


def test_inertial_forces_vanish_for_a_static_frame_and_match_closed_forms():
    rng = np.random.default_rng(3)
    m = rng.uniform(0.5, 2.0, 20)
    r = rng.normal(size=(20, 3))
    v = rng.normal(size=(20, 3))
    z = np.zeros(3)
    assert np.all(inertial_forces(m, r, v, z, z, z) == 0.0)
    # Uniform spin about z, node at rest in the frame: centrifugal m w^2 r_perp outwards.
    w = np.array([0.0, 0.0, 3.0])
    f = inertial_forces(m, r, np.zeros_like(r), z, w, z)
    r_perp = r.copy()
    r_perp[:, 2] = 0.0
    assert np.allclose(f, m[:, None] * 9.0 * r_perp)
    # Coriolis: -2 m w x v; translation: -m a0.
    f = inertial_forces(m, np.zeros_like(r), v, z, w, z)
    assert np.allclose(f, -2.0 * m[:, None] * np.cross(w, v))
    a0 = np.array([1.0, 2.0, -3.0])
    assert np.allclose(inertial_forces(m, r, v, a0, z, z), -m[:, None] * a0)
