"""The control client's wire form, its checks and its reading of the driver's answers
(r4_client.control), without a driver: a fake iceoryx2 port stands in for the bus."""

import ctypes
import time
import unittest

from r4_client import control, samples, services
from r4_client.control import (
    Driver,
    DriverRefused,
    NoAnswer,
    NoDriver,
    ResetRefused,
    StopRefused,
)
from r4_client.samples import ControlRequest, ControlResponse, DriverStatus

U64_MAX = 2**64 - 1
kind = services.request_kind


def response(ok, refusal, k, message, **status) -> ControlResponse:
    r = ControlResponse(ok=ok, refusal=refusal, kind=k)
    b = message.encode()
    r.message[: len(b)] = list(b)
    for f, v in status.items():
        setattr(r.status, f, v)
    return r


class _Answer:
    """An iceoryx2 Response: the payload at payload_ptr."""

    def __init__(self, r: ControlResponse):
        self._r = r
        self.payload_ptr = ctypes.addressof(r)
        self.deleted = False

    def delete(self):
        self.deleted = True


class _Pending:
    def __init__(self, servers, answer, after_s):
        self.number_of_server_connections = servers
        self._answer, self._at = answer, time.monotonic() + after_s
        self.deleted = False

    def receive(self):
        if self._answer is not None and time.monotonic() >= self._at:
            a, self._answer = self._answer, None
            return a
        return None

    def delete(self):
        self.deleted = True


class _Port:
    """A client port that records the bytes of each request and answers as told."""

    def __init__(self, servers=1, answer=None, after_s=0.0):
        self.sent = []
        self.servers, self.answer, self.after_s = servers, answer, after_s
        self.pending = None

    def send_copy(self, request):
        self.sent.append(ControlRequest.from_buffer_copy(request))
        self.pending = _Pending(
            self.servers, None if self.answer is None else _Answer(self.answer), self.after_s
        )
        return self.pending


def driver_with(port, namespace="lab", timeout_s=2.0) -> Driver:
    d = Driver.__new__(Driver)
    d.namespace, d.timeout_s, d.service, d._port, d._bus = (
        namespace,
        timeout_s,
        f"{namespace}/control",
        port,
        None,
    )
    return d


class LayoutTest(unittest.TestCase):
    def test_sizes_equal_the_rust_assertions(self):
        self.assertEqual(ctypes.sizeof(ControlRequest), 8 * 7 + samples.NAME_LEN)
        self.assertEqual(
            ctypes.sizeof(ControlResponse),
            8 * (5 + samples.N_JOINTS) + samples.CONTROL_MESSAGE_LEN + ctypes.sizeof(DriverStatus),
        )
        self.assertEqual(ControlRequest.type_name(), "r4.ControlRequest.v4")
        self.assertEqual(ControlResponse.type_name(), "r4.ControlResponse.v2")
        self.assertIn("ControlRequest", samples.MIRRORS)
        self.assertIn("ControlResponse", samples.MIRRORS)


class EncodeTest(unittest.TestCase):
    def test_a_stop_carries_its_kind_category_timeout_and_a_deadline_before_the_timeout(self):
        now = 5_000_000_000
        r = control.encode(kind.STOP, 2.0, 1, now_ns=now)
        self.assertEqual((r.kind, r.category), (5, 1))
        self.assertEqual(r.timeout_ns, 2_000_000_000)
        # a tenth of the timeout, at most 50 ms, is left for the way back (Rust deadline_for)
        self.assertEqual(r.deadline_ns, now + 2_000_000_000 - 50_000_000)
        self.assertEqual(r.blend_ticks, U64_MAX)
        raw = bytes(r)
        self.assertEqual(int.from_bytes(raw[0:8], "little"), 5)  # kind first
        self.assertEqual(int.from_bytes(raw[-8:], "little"), 1)  # category last
        self.assertEqual(int.from_bytes(raw[-24:-16], "little"), now + 1_950_000_000)

    def test_short_timeouts_leave_a_tenth_and_the_default_category_is_the_configured_one(self):
        self.assertEqual(control.deadline_for(0.1, now_ns=1000), 1000 + 90_000_000)
        r = control.encode(kind.STOP, 0.5)
        self.assertEqual(r.category, U64_MAX)
        self.assertGreater(r.deadline_ns, time.monotonic_ns())
        self.assertLessEqual(r.deadline_ns, time.monotonic_ns() + 450_000_000)
        self.assertEqual(control.encode(kind.RESET).kind, 6)
        self.assertEqual(control.encode(kind.RESET).category, U64_MAX)
        self.assertNotEqual(control.deadline_for(1e-12, now_ns=0), 0, "0 means no deadline")

    def test_a_category_other_than_0_1_2_or_none_is_refused(self):
        for ok in (0, 1, 2):
            self.assertEqual(control.check_category(ok), ok)
        for bad in (3, -1, 1.0, True, "1", U64_MAX):
            with self.assertRaises(ValueError, msg=repr(bad)) as e:
                control.check_category(bad)
            self.assertIn("0, 1 or 2", str(e.exception))
        for bad in (0, -1.0, float("nan"), True):
            with self.assertRaises(ValueError):
                control.check_timeout(bad)

    def test_a_bad_category_is_refused_before_anything_is_sent(self):
        port = _Port(answer=response(1, 0, kind.STOP, "stopped"))
        d = driver_with(port)
        with self.assertRaises(ValueError):
            d.stop(category=3)
        self.assertEqual(port.sent, [])


class DecodeTest(unittest.TestCase):
    def test_an_operators_stop_reads_as_r4_status_json_says_it(self):
        r = response(
            1,
            0,
            kind.STOP,
            "stopped (category 1): stopped by an operator; `r4 reset` clears it",
            tick=1234,
            safety_state=services.safety_state.STOPPING,
            safety_kind=services.safety_kind.OPERATOR,
            safety_joint=U64_MAX,
            safety_value=0.0,
            safety_limit=0.0,
            safety_tick=1230,
            safety_category=1,
            safety_stops=1,
        )
        got = control.decode(kind.STOP, r)
        self.assertTrue(got.ok)
        self.assertEqual(got.status.tick, 1234)
        self.assertIn("stopped by an operator", got.message)
        self.assertEqual(
            got.safety,
            {
                "state": "stopping",
                "stops": 1,
                "kind": "operator",
                "joint": None,
                "value": 0.0,
                "limit": 0.0,
                "tick": 1230,
                "category": 1,
                "text": "stopped by an operator",
            },
        )

    def test_a_joint_stop_names_the_joint_1_based_and_no_stop_names_nothing(self):
        r = response(
            1,
            0,
            kind.STATUS,
            "ok",
            safety_state=services.safety_state.STOPPED,
            safety_kind=services.safety_kind.JOINT_POSITION,
            safety_joint=0,
            safety_value=1.2623,
            safety_limit=1.25,
            safety_tick=7,
            safety_category=2,
            safety_stops=3,
        )
        s = control.decode(kind.STATUS, r).safety
        self.assertEqual(
            (s["state"], s["kind"], s["joint"], s["stops"]), ("stopped", "joint_position", 1, 3)
        )
        # the sentence of Rust safety_kind::describe
        self.assertEqual(
            s["text"], "joint 1 would reach 1.262 rad while braking, beyond its limit 1.250 rad"
        )
        # a NaN is never within a limit; Rust writes it "NaN", and the JSON has no number
        r.status.safety_kind, r.status.safety_value = services.safety_kind.JOINT_SPEED, float("nan")
        s = control.decode(kind.STATUS, r).safety
        self.assertEqual(s["text"], "joint 1 at NaN rad/s, beyond its limit ±1.25 rad/s")
        self.assertIsNone(s["value"])
        fresh = control.decode(kind.STATUS, response(1, 0, kind.STATUS, "ok")).safety
        self.assertEqual(fresh["state"], "ok")
        self.assertTrue(all(fresh[k] is None for k in fresh if k not in ("state", "stops")))

    def test_refusals_raise_their_typed_error_with_the_drivers_sentence(self):
        why = (
            "reset refused, the cause persists: joint 2 at 3.10 rad/s, beyond its limit "
            "±3.00 rad/s"
        )
        r = response(0, services.refusal.CAUSE_PERSISTS, kind.RESET, why)
        with self.assertRaises(ResetRefused) as e:
            control.decode(kind.RESET, r)
        self.assertEqual(e.exception.message, why)
        self.assertEqual(e.exception.refusal, services.refusal.CAUSE_PERSISTS)
        self.assertIn(why, str(e.exception))
        self.assertIn("the cause persists", e.exception.reason)
        r = response(0, services.refusal.BAD_REQUEST, kind.STOP, "a stop's category is 0, 1 or 2")
        with self.assertRaises(StopRefused) as e:
            control.decode(kind.STOP, r)
        self.assertIsInstance(e.exception, DriverRefused)
        self.assertIn("bad request", str(e.exception))


class AskTest(unittest.TestCase):
    def test_the_answer_is_read_from_the_response_and_every_loan_returned(self):
        port = _Port(answer=response(1, 0, kind.RESET, "not stopped: nothing to reset"))
        got = driver_with(port).reset()
        self.assertEqual(got.message, "not stopped: nothing to reset")
        self.assertEqual(port.sent[0].kind, kind.RESET)
        self.assertNotEqual(port.sent[0].deadline_ns, 0)
        self.assertTrue(port.pending.deleted)

    def test_no_driver_fails_at_once_naming_the_namespace(self):
        port = _Port(servers=0)
        t0 = time.monotonic()
        with self.assertRaises(NoDriver) as e:
            driver_with(port, "cell-7").stop(1)
        self.assertLess(time.monotonic() - t0, 0.5)
        self.assertIn("namespace cell-7", str(e.exception))
        self.assertIn("cell-7/control", str(e.exception))
        self.assertTrue(port.pending.deleted)

    def test_a_driver_that_does_not_answer_in_time_is_named_after_its_timeout(self):
        port = _Port(answer=response(1, 0, kind.STOP, "late"), after_s=5.0)
        t0 = time.monotonic()
        with self.assertRaises(NoAnswer) as e:
            driver_with(port, "cell-8").stop(timeout_s=0.2)
        took = time.monotonic() - t0
        self.assertGreaterEqual(took, 0.2)
        self.assertLess(took, 1.5)
        self.assertIn("namespace cell-8", str(e.exception))
        self.assertIn("200 ms", str(e.exception))
        self.assertEqual(port.sent[0].timeout_ns, 200_000_000)


if __name__ == "__main__":
    unittest.main()
