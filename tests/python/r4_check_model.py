"""r4_client.model against the Rust model, through `r4 kin` (run by tests/tests/python.rs).

At several plate positions P: q = IK(P) from `r4 kin ik`; the Python J_m(q, P) must equal
`r4 kin jacobian` (the Rust J_m) to rounding, and each of its columns ∂q/∂x_j must equal the
central difference of `r4 kin ik` around P; H must invert J_m from the left.

usage: python r4_check_model.py PATH/TO/r4
Prints one JSON object (the largest errors) and exits 1 when a check fails.
"""

import json
import subprocess
import sys

import numpy as np

from r4_client.env import Geometry
from r4_client.model import Robot

# robot.toml as shipped (the same numbers `r4 kin` uses without --config-dir)
GEOMETRY = Geometry(r_b=0.135, r_tp=0.05, l=0.2, forearm=0.53)
POINTS = [
    (0.0, 0.0, -0.55),
    (0.1, 0.1, -0.55),
    (-0.1, -0.1, -0.525),
    (0.07, -0.12, -0.53),
    (-0.15, 0.05, -0.62),
    (0.02, 0.18, -0.48),
]
STEP = 1e-6


def kin(r4, what, p):
    # positional notation: `r4 kin` reads "-1e-06" as an option
    args = [f"{v:.17f}" for v in p]
    out = subprocess.run([r4, "kin", what, *args, "--json"], capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(f"r4 kin {what} {' '.join(args)} failed: {out.stderr}")
    return json.loads(out.stdout)


def ik(r4, p):
    return np.array(kin(r4, "ik", p)["q"])


def main():
    r4 = sys.argv[1]
    robot = Robot(GEOMETRY)
    worst = {"vs_rust": 0.0, "vs_finite_differences": 0.0, "h_jm_minus_identity": 0.0}
    for p in POINTS:
        q = ik(r4, p)
        jm = robot.jm(q, p)
        rust = np.array(kin(r4, "jacobian", p)["jm"])
        worst["vs_rust"] = max(
            worst["vs_rust"], float(np.max(np.abs(jm - rust) / (1 + np.abs(rust))))
        )
        for j in range(3):
            a, b = list(p), list(p)
            a[j] += STEP
            b[j] -= STEP
            fd = (ik(r4, a) - ik(r4, b)) / (2 * STEP)
            err = float(np.max(np.abs(jm[:, j] - fd) / (1 + np.abs(fd))))
            worst["vs_finite_differences"] = max(worst["vs_finite_differences"], err)
        h = Robot.h(jm)
        worst["h_jm_minus_identity"] = max(
            worst["h_jm_minus_identity"], float(np.max(np.abs(h @ jm - np.eye(3))))
        )
    # Rounding only against the Rust J_m; the central differences' own error (h² terms and
    # the printed digits) is about 1e-10 here: 1e-7 leaves room and still catches any
    # wrong sign, leg order or term, which are errors of order 1.
    ok = (
        worst["vs_rust"] < 1e-12
        and worst["vs_finite_differences"] < 1e-7
        and worst["h_jm_minus_identity"] < 1e-12
    )
    print(json.dumps({"points": len(POINTS), "worst": worst, "ok": ok}))
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
