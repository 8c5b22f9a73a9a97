"""Batched frame kinematics: per-frame point accelerations, for many frames' nodes at once."""

import numpy as np

from nnwarp.nn.rotation import rotations_from_curl
from nnwarp.sim.frames import FrameMotion, inertial_forces


def test_point_acceleration_is_the_fictitious_force_per_mass():
    rng = np.random.default_rng(7)
    d, n = 4, 9
    R = rotations_from_curl(rng.normal(size=(d, 3)))
    motion = FrameMotion(R, *(rng.normal(size=(d, 3)) for _ in range(5)))
    a, A, B = motion.point_acceleration()
    r, v, m = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.random(n) + 0.5
    for k in range(d):
        expected = inertial_forces(
            m,
            r,
            v,
            R[k].T @ motion.acceleration[k],
            np.tile(motion.omega[k], (n, 1)),
            np.tile(motion.alpha[k], (n, 1)),
        )
        got = -m[:, None] * (a[k] + r @ A[k].T + v @ B[k].T)
        assert np.allclose(got, expected, rtol=0, atol=1e-12)
