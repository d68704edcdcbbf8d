"""Dual-space PD with the model's feedforward: the Rust ``Feedforward`` law (paper eq. 4,
shared/r4-control/src/feedforward.rs) without its integral term (K_i = 0):

    Γ = Hᵀ (K_p e + K_d ė + K_ffc ẍ_d) + K_ffj q̈_d,  e = H (q_d − q),  ė = H (q̇_d − q̇)

Run it as ``r4-controller --name python-pd`` (config/controllers/python-pd.toml), which sets
the environment of r4_client.env; gains from its [params]: kp, kd, k_ffc, k_ffj, live
(``r4 param set python-pd kp 9000``).
"""

import logging
import sys

import numpy as np

from r4_client import (
    BusError,
    CommandRefused,
    Controller,
    ControllerError,
    EnvError,
    Gain,
    GainError,
    Tick,
)
from r4_client.model import Robot, SingularPose

#: The live gains: key, unit, bounds of a change (a file's [tunable] may override them).
GAINS = [
    Gain("kp", "N/m", 0.0, 40_000.0),
    Gain("kd", "N·s/m", 0.0, 400.0),
    Gain("k_ffc", "kg", 0.0, 5.0),
    Gain("k_ffj", "kg·m²", 0.0, 0.1),
]


class DualSpacePd:
    """The law: no state of its own, so reset and activation need nothing."""

    def __init__(self, robot: Robot):
        self.robot = robot

    def update(self, tick: Tick, kp: float, kd: float, k_ffc: float, k_ffj: float) -> np.ndarray:
        """Γ(k) from State(k) and Reference(k); SingularPose where J_m is unbounded."""
        h = Robot.h(self.robot.jm(tick.q, tick.x))
        # paper eq. 3: small Cartesian errors from joint errors, Δx ≈ H Δq
        e = h @ (tick.q_d - tick.q)
        e_dot = h @ (tick.q_dot_d - tick.q_dot)
        f = kp * e + kd * e_dot + k_ffc * tick.x_ddot_d
        return h.T @ f + k_ffj * tick.q_ddot_d


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    ctl = Controller.open()
    # values from [params], else these; r4 param and r4 foxglove change them live
    gains = ctl.serve_gains(GAINS, [8000.0, 40.0, 0.825, 0.012])
    law = DualSpacePd(Robot(ctl.env.robot.geometry))
    for tick in ctl.ticks():
        try:
            torque = law.update(tick, *gains.values)
        except SingularPose:
            continue  # no answer at this pose: send nothing (the driver repeats, then holds)
        ctl.send(tick, torque)


if __name__ == "__main__":
    try:
        main()
    except (EnvError, BusError, ControllerError, GainError, CommandRefused) as e:
        sys.exit(f"r4_client.examples.pd: {e}")  # a sentence, not a traceback
