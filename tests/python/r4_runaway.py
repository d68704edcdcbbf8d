"""The runaway of issue 29, for tests/tests/safety.rs: a controller written the way the Python
docs show (r4_client and the example PD law) that runs the PD for ACTIVE_TICKS ticks while
active, then sends +20 N·m open loop on joint 1 (a plausible bug), until SIGTERM.

usage: python r4_runaway.py ACTIVE_TICKS   (the environment of r4_client.env describes it)
"""

import logging
import sys

from r4_client import Controller
from r4_client.examples.pd import DualSpacePd
from r4_client.model import Robot


def main():
    active_ticks = int(sys.argv[1])
    logging.basicConfig(level=logging.WARNING)
    ctl = Controller.open()
    p = ctl.env.param
    gains = [p("kp"), p("kd"), p("k_ffc"), p("k_ffj")]
    law = DualSpacePd(Robot(ctl.env.robot.geometry))
    active = 0
    for tick in ctl.ticks():
        active += 1 if tick.active else 0
        if active > active_ticks:
            torque = [20.0, 0.0, 0.0, 0.0]
        else:
            torque = law.update(tick, *gains).tolist()
        ctl.send(tick, torque)


if __name__ == "__main__":
    main()
