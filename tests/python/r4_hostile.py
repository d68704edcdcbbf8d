"""A hostile Python controller for tests/tests/python.rs, written with r4_client.

For each tick k below BAD_TICKS it first tries a command the driver must reject (even k: a
NaN torque; odd k: a stale tick, stamped k − 3), which r4_client refuses itself
(CommandRefused); then it sends that command anyway with ``check=False``, and after it the
valid torque of the example PD law for tick k. The first command for a tick is the answer:
after a NaN the valid one is a duplicate, and the driver repeats the torque it applied over the
tick before (a rejected tick's fallback); after a stale one (no answer for tick k) the valid one
is applied. From State(k+1) it reads what the driver applied over [t_k, t_k+1)
(``torque_prev``) and counts torques that were not finite, or not exactly what it expected. At
tick BAD_TICKS it prints its counts as one JSON line and goes on with valid commands only, until
SIGTERM.

usage: python r4_hostile.py BAD_TICKS   (the environment of r4_client.env describes the instance)
"""

import json
import logging
import math
import sys

from r4_client import CommandRefused, Controller
from r4_client.examples.pd import DualSpacePd
from r4_client.model import Robot


def main():
    bad_ticks = int(sys.argv[1])
    logging.basicConfig(level=logging.WARNING)
    ctl = Controller.open()
    p = ctl.env.param
    gains = [p("kp"), p("kd"), p("k_ffc"), p("k_ffj")]
    law = DualSpacePd(Robot(ctl.env.robot.geometry))
    counts = {
        "bad_sent": 0,
        "nan_sent": 0,
        "stale_sent": 0,
        "refused_locally": 0,
        "applied_checked": 0,
        "nonfinite_applied": 0,
        "applied_mismatch": 0,
    }
    counts["repeated_after_nan"] = 0
    sent = {}  # tick -> the valid torque published for it
    applied_over = {}  # tick -> the torque the driver applied over it
    reported = False
    for tick in ctl.ticks():
        k = tick.k
        valid = sent.pop(k - 1, None)
        applied = list(tick.state.torque_prev)
        applied_over[k - 1] = applied
        applied_over.pop(k - 3, None)
        # Tick 0 is the driver's own hold until the first command; compare from tick 1 on.
        if valid is not None and k >= 2:
            nan_tick = (k - 1) < bad_ticks and (k - 1) % 2 == 0
            expected = applied_over.get(k - 2) if nan_tick else valid
            counts["applied_checked"] += 1
            if not all(math.isfinite(v) for v in applied):
                counts["nonfinite_applied"] += 1
            elif applied != expected:
                counts["applied_mismatch"] += 1
            elif nan_tick:
                counts["repeated_after_nan"] += 1
        torque = law.update(tick, *gains).tolist()
        if k < bad_ticks and tick.newest:
            bad, stamp = ([math.nan, 0.0, 0.0, 0.0], None) if k % 2 == 0 else (torque, k - 3)
            try:
                ctl.send(tick, bad, stamp=stamp)
            except CommandRefused:
                counts["refused_locally"] += 1
            ctl.send(tick, bad, check=False, stamp=stamp)
            counts["bad_sent"] += 1
            counts["nan_sent" if stamp is None else "stale_sent"] += 1
        if ctl.send(tick, torque, check=False):
            sent[k] = torque
        if k >= bad_ticks and not reported:
            print(json.dumps(counts), flush=True)
            reported = True


if __name__ == "__main__":
    main()
