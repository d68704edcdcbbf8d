"""The host's pure parts: the reference window, held references, the command rules."""

import math
import unittest

import numpy as np

from r4_client.controller import (
    CommandRefused,
    ReferenceWindow,
    Tick,
    check_command,
    held_reference,
)
from r4_client.samples import Reference, State, segment


def ref(tick, plan_epoch=1, x=0.0):
    return Reference(tick=tick, plan_epoch=plan_epoch, x_d=(x, 0.0, -0.55))


class WindowTest(unittest.TestCase):
    def test_references_are_found_by_tick(self):
        w = ReferenceWindow(16)
        for k in range(10, 20):
            w.insert(ref(k))
        self.assertEqual(w.get(15).tick, 15)
        self.assertIsNone(w.get(9))
        self.assertEqual(w.newest, 19)

    def test_a_newer_plan_wins_the_same_tick_and_an_older_one_never_does(self):
        w = ReferenceWindow(16)
        w.insert(ref(5, plan_epoch=2, x=0.02))
        w.insert(ref(5, plan_epoch=1, x=0.01))
        self.assertEqual(w.get(5).x_d[0], 0.02)
        w.insert(ref(5, plan_epoch=3, x=0.03))
        self.assertEqual(w.get(5).x_d[0], 0.03)

    def test_a_tick_overwritten_in_the_ring_is_gone(self):
        w = ReferenceWindow(8)
        w.insert(ref(3))
        w.insert(ref(11))
        self.assertIsNone(w.get(3))
        self.assertEqual(w.get(11).tick, 11)


class HeldTest(unittest.TestCase):
    def test_a_held_reference_keeps_the_point_at_rest(self):
        base = Reference(
            tick=7,
            x_d=(0.01, 0.02, -0.5),
            x_dot_d=(1.0, 1.0, 1.0),
            x_ddot_d=(5.0, 5.0, 5.0),
            q_d=(0.1, 0.2, 0.3, 0.4),
            q_dot_d=(1.0,) * 4,
            gripper=1,
            cycle=3,
            plan_epoch=9,
        )
        h = held_reference(base, 12, 1e-4)
        self.assertEqual((h.tick, h.segment, h.cycle, h.plan_epoch, h.gripper), (12, 99, 3, 9, 0))
        self.assertAlmostEqual(h.t, 12e-4)
        self.assertEqual(list(h.x_d), [0.01, 0.02, -0.5])
        self.assertEqual(list(h.q_d), [0.1, 0.2, 0.3, 0.4])
        self.assertEqual(list(h.x_dot_d) + list(h.x_ddot_d), [0.0] * 6)
        self.assertEqual(list(h.q_dot_d) + list(h.q_ddot_d), [0.0] * 8)
        self.assertEqual(h.segment, segment.HOLD)


class TickTest(unittest.TestCase):
    def test_numpy_views_read_the_samples(self):
        s = State(tick=4, q=(0.1, 0.2, 0.3, 0.4), x=(0.0, 0.01, -0.55), q_dot=(1, 2, 3, 4))
        r = Reference(tick=4, q_d=(1.0, 1.0, 1.0, 1.0), x_ddot_d=(0.0, 0.0, 9.0))
        t = Tick(s, r, False)
        np.testing.assert_array_equal(t.q, [0.1, 0.2, 0.3, 0.4])
        np.testing.assert_array_equal(t.q_dot, [1, 2, 3, 4])
        np.testing.assert_array_equal(t.x, [0.0, 0.01, -0.55])
        np.testing.assert_array_equal(t.x_ddot_d, [0.0, 0.0, 9.0])
        np.testing.assert_array_equal(t.q_d - t.q, [0.9, 0.8, 0.7, 0.6])


class CheckTest(unittest.TestCase):
    def tick(self):
        return Tick(State(tick=100), Reference(tick=100), False)

    def test_finite_torques_for_this_tick_pass(self):
        self.assertEqual(check_command(self.tick(), np.array([1.0, 2, 3, 4])), [1, 2, 3, 4])
        self.assertEqual(check_command(self.tick(), [500.0, 0, 0, 0]), [500, 0, 0, 0])

    def test_what_the_driver_rejects_is_refused_with_the_rule(self):
        t = self.tick()
        for torque, stamp, words in [
            ([math.nan, 0, 0, 0], None, "not finite"),
            ([0, math.inf, 0, 0], None, "not finite"),
            ([0, 0, 0], None, "3 torques"),
            (["a", 0, 0, 0], None, "not numbers"),
            ([0, 0, 0, 0], 97, "stale"),
            ([0, 0, 0, 0], 101, "future"),
        ]:
            with self.assertRaises(CommandRefused, msg=words) as e:
                check_command(t, torque, stamp)
            self.assertIn(words, str(e.exception))
        t.sent = True
        with self.assertRaises(CommandRefused) as e:
            check_command(t, [0, 0, 0, 0])
        self.assertIn("second command", str(e.exception))


if __name__ == "__main__":
    unittest.main()
