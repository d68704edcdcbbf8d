"""Dual-space PD with the model's feedforward: the Rust ``Feedforward`` law (paper eq. 4,
shared/r4-control/src/feedforward.rs) without its integral term (K_i = 0):

    Γ = Hᵀ (K_p e + K_d ė + K_ffc ẍ_d) + K_ffj q̈_d,  e = H (q_d − q),  ė = H (q̇_d − q̇)

Run it as ``r4-controller --name python-pd`` (config/controllers/python-pd.toml), which sets
the environment of r4_client.env; gains from its [params]: kp, kd, k_ffc, k_ffj.
"""

import logging
import sys

import numpy as np

from r4_client import BusError, Controller, ControllerError, EnvError, Tick
from r4_client.model import Robot, SingularPose


class DualSpacePd:
    """The law: no state of its own, so reset and activation need nothing."""

    def __init__(self, robot: Robot, kp: float, kd: float, k_ffc: float, k_ffj: float):
        self.robot = robot
        self.kp, self.kd, self.k_ffc, self.k_ffj = kp, kd, k_ffc, k_ffj

    def update(self, tick: Tick) -> np.ndarray:
        """Γ(k) from State(k) and Reference(k); SingularPose where J_m is unbounded."""
        h = Robot.h(self.robot.jm(tick.q, tick.x))
        # paper eq. 3: small Cartesian errors from joint errors, Δx ≈ H Δq
        e = h @ (tick.q_d - tick.q)
        e_dot = h @ (tick.q_dot_d - tick.q_dot)
        f = self.kp * e + self.kd * e_dot + self.k_ffc * tick.x_ddot_d
        return h.T @ f + self.k_ffj * tick.q_ddot_d


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    ctl = Controller.open()
    p = ctl.env.param
    law = DualSpacePd(Robot(ctl.env.robot.geometry), p("kp"), p("kd"), p("k_ffc"), p("k_ffj"))
    for tick in ctl.ticks():
        try:
            torque = law.update(tick)
        except SingularPose:
            continue  # no answer at this pose: send nothing (the driver repeats, then holds)
        ctl.send(tick, torque)


if __name__ == "__main__":
    try:
        main()
    except (EnvError, BusError, ControllerError) as e:
        sys.exit(f"r4_client.examples.pd: {e}")  # a sentence, not a traceback
