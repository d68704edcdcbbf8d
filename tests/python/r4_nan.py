"""An instance that answers every tick with a NaN torque (``check=False``: r4_client would
refuse it itself), for tests/tests/python.rs: the driver must take each rejected command as the
instance's answer for its tick, not wait for another.

usage: python r4_nan.py   (the environment of r4_client.env describes the instance)
"""

import logging
import math

from r4_client import Controller


def main():
    logging.basicConfig(level=logging.WARNING)
    ctl = Controller.open()
    for tick in ctl.ticks():
        ctl.send(tick, [math.nan, 0.0, 0.0, 0.0], check=False)


if __name__ == "__main__":
    main()
