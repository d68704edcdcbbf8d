"""J_m and H against each other and against q̇ = J_m ẋ along a motion (the cross-check with
the Rust model is tests/python/r4_check_model.py, run by tests/tests/python.rs)."""

import unittest

import numpy as np

from r4_client.env import Geometry
from r4_client.model import Robot, SingularPose

PAPER = Geometry(r_b=0.135, r_tp=0.05, l=0.2, forearm=0.53)


def ik(g, x):
    """Closed-form IK of docs/model.md (elbow-out), only for this test."""
    u = [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)]
    q = []
    for ux, uy in u:
        d = np.array(x) - (g.r_b - g.r_tp) * np.array([ux, uy, 0.0])
        a, b = d[0] * ux + d[1] * uy, -d[2]
        k = (d @ d + g.l**2 - g.forearm**2) / (2 * g.l)
        q.append(np.arctan2(b, a) - np.arccos(k / np.hypot(a, b)))
    return np.array(q)


class ModelTest(unittest.TestCase):
    def test_h_is_the_left_inverse_of_jm(self):
        r = Robot(PAPER)
        for x in ([0.0, 0.0, -0.55], [0.1, -0.1, -0.5], [-0.12, 0.05, -0.6]):
            jm = r.jm(ik(PAPER, x), x)
            np.testing.assert_allclose(Robot.h(jm) @ jm, np.eye(3), atol=1e-12)
            np.testing.assert_allclose(Robot.h(jm), np.linalg.pinv(jm), atol=1e-10)

    def test_jm_maps_plate_velocity_to_joint_velocity(self):
        r = Robot(PAPER)
        x, v, h = np.array([0.07, -0.12, -0.53]), np.array([0.3, -0.2, 0.1]), 1e-6
        fd = (ik(PAPER, x + h * v) - ik(PAPER, x - h * v)) / (2 * h)
        np.testing.assert_allclose(r.jm(ik(PAPER, x), x) @ v, fd, rtol=1e-6, atol=1e-9)

    def test_a_stretched_leg_is_singular(self):
        # Leg 0 straight along u_0 at q = 0: arm and forearm aligned, s_0 = 0.
        g = PAPER
        x = [g.r_b - g.r_tp + g.l + g.forearm, 0.0, 0.0]
        with self.assertRaises(SingularPose) as e:
            Robot(g).jm([0.0, 0.0, 0.0, 0.0], x)
        self.assertIn("leg 0", str(e.exception))


if __name__ == "__main__":
    unittest.main()
