"""Stops and resets the driver of a namespace from Python (r4_client.control), for
tests/tests/python_stop.rs: one JSON line per step on stdout; before each step after the first
it waits for a line on stdin (the test checks the stack in between).

    python r4_stop.py NAMESPACE EMPTY_NAMESPACE

Steps: "stop" (category 1), "reset", "category3" (refused locally), "no_driver" (a request to
EMPTY_NAMESPACE, where no driver runs), "stalled" (a stop with a 500 ms timeout to the driver
the test has stopped with SIGSTOP).
"""

import json
import sys
import time

from r4_client.control import Driver, DriverRefused, NoAnswer, NoDriver


def say(step, **fields):
    print(json.dumps({"step": step, **fields}), flush=True)


def wait_for_the_test():
    if not sys.stdin.readline():
        sys.exit("the test closed stdin")


def result(step, ask):
    t0 = time.monotonic()
    try:
        r = ask()
        say(step, elapsed_s=time.monotonic() - t0, **r.as_dict())
    except (DriverRefused, NoDriver, NoAnswer, ValueError) as e:
        say(step, ok=False, error=str(e), type=type(e).__name__, elapsed_s=time.monotonic() - t0)


def main():
    ns, empty = sys.argv[1], sys.argv[2]
    with Driver(ns) as driver:
        result("stop", lambda: driver.stop(category=1))
        wait_for_the_test()
        result("reset", driver.reset)
        wait_for_the_test()
        result("category3", lambda: driver.stop(category=3))
        with Driver(empty, timeout_s=1.0) as nobody:
            result("no_driver", nobody.status)
        wait_for_the_test()
        result("stalled", lambda: driver.stop(category=2, timeout_s=0.5))
        wait_for_the_test()
        result("status", driver.status)


if __name__ == "__main__":
    main()
