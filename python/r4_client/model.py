"""What a law needs of R4's kinematic model, in numpy (docs/model.md, "Conventions and
frames"; ``shared/r4-model/src/kinematics.rs``).

Legs at α_i = i·π/2 with u_i = (cos α_i, sin α_i, 0); the arm of leg i points along
e_i(q_i) = cos q_i·u_i − sin q_i·z, its derivative w_i = −sin q_i·u_i − cos q_i·z. The forearm
vector is n_i = x + r_tp·u_i − (r_b·u_i + l·e_i), and s_i = l·(n_i·w_i). Then

- J_m (4×3, q̇ = J_m ẋ): row i is n_iᵀ / s_i (``Robot::jm``);
- H = (J_mᵀ J_m)⁻¹ J_mᵀ (3×4, ẋ = H q̇ for consistent motions; paper eq. 3).
"""

import math
from typing import Sequence

import numpy as np

from .env import Geometry

#: |s_i| below this fraction of l·L counts as singular (as in kinematics.rs).
SINGULAR_FRACTION = 1e-6

# u_i = (cos α_i, sin α_i), exact: cos(π/2) is 6e-17 in floating point (as in Robot::new).
_U = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))


class SingularPose(ArithmeticError):
    """Arm and forearm of a leg are (nearly) aligned: J_m is unbounded there."""


class Robot:
    """R4's kinematics for one geometry. Arrays in and out are numpy float64; the per-leg
    arithmetic runs on Python floats, because numpy's overhead per call on 4-element vectors
    is several times the arithmetic (J_m takes about 5 µs this way, 25 µs vectorised)."""

    def __init__(self, geometry: Geometry):
        self.geometry = geometry
        self._singular = SINGULAR_FRACTION * geometry.l * geometry.forearm

    def jm(self, q: Sequence[float], x: Sequence[float]) -> np.ndarray:
        """J_m (4×3) at a consistent measured pair (q, x): row i is n_iᵀ / s_i. Raises
        SingularPose where a leg is at a serial singularity."""
        g = self.geometry
        l, d = g.l, g.r_b - g.r_tp
        x0, x1, x2 = (float(v) for v in x)
        rows = []
        for leg, ((ux, uy), qi) in enumerate(zip(_U, (float(v) for v in q))):
            c, s = math.cos(qi), math.sin(qi)
            # n = x − (r_b − r_tp)·u − l·e, e = c·u − s·z
            a = d + l * c
            nx, ny, nz = x0 - a * ux, x1 - a * uy, x2 + l * s
            # s_i = l·(n·w), w = −s·u − c·z
            si = l * (-s * (ux * nx + uy * ny) - c * nz)
            if abs(si) < self._singular:
                raise SingularPose(
                    f"leg {leg} is at a serial singularity at x = ({x0:.4f}, {x1:.4f}, "
                    f"{x2:.4f}) m (arm and forearm aligned)"
                )
            rows.append((nx / si, ny / si, nz / si))
        return np.array(rows)

    @staticmethod
    def h(jm: np.ndarray) -> np.ndarray:
        """H = (J_mᵀ J_m)⁻¹ J_mᵀ (3×4), the least-squares inverse of J_m. J_mᵀ J_m is
        symmetric positive definite wherever J_m is defined; its inverse is the adjugate over
        the determinant (cheaper than numpy.linalg's general solver on a 3×3)."""
        (a, b, c), (_, e, f), (_, _, i) = (jm.T @ jm).tolist()
        # cofactors of the symmetric [[a, b, c], [b, e, f], [c, f, i]]
        c00, c01, c02 = e * i - f * f, c * f - b * i, b * f - c * e
        c11, c12, c22 = a * i - c * c, b * c - a * f, a * e - b * b
        det = a * c00 + b * c01 + c * c02
        inv = np.array([[c00, c01, c02], [c01, c11, c12], [c02, c12, c22]]) / det
        return inv @ jm.T
