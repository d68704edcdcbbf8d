"""The live gains of a Python controller (r4_client.params), against the rules of the Rust
host (shared/r4-stack/src/tuning.rs): values from [params] or defaults, bounds from [tunable],
ramps that move one step per tick from where the gain is, refusals that change nothing."""

import unittest

from r4_client import services
from r4_client.params import Gain, GainError, Gains
from r4_client.samples import ParamRequest, make_name

TABLE = [Gain("kp", "N/m", 0.0, 100.0), Gain("kd", "N·s/m", 0.0, 10.0)]


class FakeActive:
    """Stands in for an iceoryx2 ActiveRequest: only identity matters to Gains."""


def request(op, key="-", value=0.0, ramp=0, index=0):
    return ParamRequest(
        op=op,
        index=index,
        key=make_name(key),
        value=value,
        ramp_ticks=ramp,
        origin=make_name("test"),
    )


class GainsTest(unittest.TestCase):
    def test_values_come_from_params_or_defaults_and_bounds_from_tunable(self):
        g = Gains(TABLE, [1.0, 0.5], {"kp": 50}, {"kd": (0.0, 1.0)}, "mine")
        self.assertEqual(g.values, [50.0, 0.5])
        self.assertEqual(g["kd"], 0.5)
        self.assertEqual(g.bounds, [(0.0, 100.0), (0.0, 1.0)])

    def test_a_table_or_file_that_does_not_fit_is_refused_naming_the_key(self):
        with self.assertRaisesRegex(GainError, "one default value per gain"):
            Gains(TABLE, [1.0], {}, {}, "mine")
        with self.assertRaisesRegex(GainError, r"`kd` is 20.0, outside its live bounds \[0.0, 10.0\]"):
            Gains(TABLE, [1.0, 20.0], {}, {}, "mine")
        with self.assertRaisesRegex(GainError, "tunable.kq.*one of kp, kd"):
            Gains(TABLE, [1.0, 1.0], {}, {"kq": (0.0, 1.0)}, "mine")
        with self.assertRaisesRegex(GainError, "`kp` must be a finite number"):
            Gains(TABLE, [1.0, 1.0], {"kp": "high"}, {}, "mine")
        with self.assertRaisesRegex(
            GainError, r"params.kpp.*controllers/mine.toml.*keys are kp, kd"
        ):
            Gains(TABLE, [1.0, 1.0], {"kpp": 1.0}, {}, "mine")
        with self.assertRaisesRegex(GainError, "declared twice"):
            Gains([TABLE[0], TABLE[0]], [1.0, 1.0], {}, {}, "mine")
        # issue 27, defect 4: [tunable] may only narrow the table's range
        with self.assertRaisesRegex(GainError, r"tunable.kp.*valid range \[0.0, 100.0\]"):
            Gains(TABLE, [1.0, 1.0], {}, {"kp": (-100000.0, 40.0)}, "mine")
        with self.assertRaisesRegex(GainError, "valid range"):
            Gains(TABLE, [1.0, 1.0], {}, {"kp": (0.0, 1e300)}, "mine")

    def test_a_ramp_moves_linearly_and_a_new_change_starts_from_where_it_is(self):
        g = Gains(TABLE, [0.0, 0.0], {}, {}, "mine")
        op = services.param_op
        self.assertIsNone(g._answer(request(op.SET, "kp", 40.0, 4), FakeActive(), 0.0))
        seen = []
        for k in range(10, 13):
            g.advance(k, k * 1e-4)
            seen.append(g["kp"])
        self.assertEqual(seen, [10.0, 20.0, 30.0])
        self.assertEqual(g._describe(op.GET, 0).target, 40.0)
        self.assertIsNone(g._answer(request(op.SET, "kp", 0.0, 0), FakeActive(), 0.0))
        g.advance(13, 13e-4)
        self.assertEqual(g["kp"], 0.0)
        events = [e for _, e in g._started]
        self.assertEqual([(e.tick, e.old, e.new) for e in events], [(10, 0.0, 40.0), (13, 30.0, 0.0)])
        answer = g._started_answer(*g._started[0])
        self.assertEqual((answer.ok, answer.applied_tick, answer.taken_tick), (1, 10, 0))

    def test_refusals_name_the_reason_and_change_nothing(self):
        g = Gains(TABLE, [1.0, 1.0], {}, {}, "mine")
        op, no = services.param_op, services.param_refusal
        cases = [
            (request(op.SET, "kq", 1.0), no.UNKNOWN_KEY),
            (request(op.SET, "kp", float("nan")), no.OUT_OF_BOUNDS),
            (request(op.SET, "kp", 100.5), no.OUT_OF_BOUNDS),
            (request(op.SET, "kp", -1.0), no.OUT_OF_BOUNDS),
            (request(op.SET, "kp", 1.0, services.MAX_RAMP_TICKS + 1), no.BAD_REQUEST),
            (request(op.LIST, index=2), no.UNKNOWN_KEY),
            (request(9), no.BAD_REQUEST),
        ]
        for req, code in cases:
            r = g._answer(req, FakeActive(), 0.0)
            self.assertEqual((r.ok, r.refusal), (0, code), bytes(r.message))
        g.advance(0, 0.0)
        self.assertEqual(g.values, [1.0, 1.0])
        listed = g._answer(request(op.LIST, index=1), FakeActive(), 0.0)
        self.assertEqual((listed.ok, listed.count, listed.max), (1, 2, 10.0))


if __name__ == "__main__":
    unittest.main()
