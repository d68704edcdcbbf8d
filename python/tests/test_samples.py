"""The mirrors' layouts as the Rust compile-time assertions state them (samples.rs)."""

import ctypes
import unittest

from r4_client import samples
from r4_client.samples import Command, DriverStatus, Reference, State, make_name, name_str


class LayoutTest(unittest.TestCase):
    def test_sizes_equal_the_rust_assertions(self):
        n = samples.NAME_LEN
        self.assertEqual(ctypes.sizeof(State), 8 * (2 + 4 + 4 + 3 + 3 + 4 + 4) + 2 * n)
        self.assertEqual(ctypes.sizeof(Reference), 8 * (2 + 3 * 3 + 4 * 3 + 5))
        self.assertEqual(ctypes.sizeof(Command), 8 * (2 + 4 + samples.MAX_ESTIMATES + 4) + n)
        self.assertEqual(
            ctypes.sizeof(DriverStatus),
            8 * (2 + 1 + 1 + 3 + 9 + 2 + 4 + 9 + 8 + 3)
            + 3 * n
            + samples.SWAP_RECORDS * ctypes.sizeof(samples.SwapRecord)
            + samples.MAX_CONTROLLERS * (8 * 5 + n),
        )

    def test_a_swap_record_is_as_big_as_in_rust(self):
        self.assertEqual(ctypes.sizeof(samples.SwapRecord), 8 * 10 + 2 * samples.NAME_LEN)

    def test_every_mirror_is_8_byte_aligned_without_padding(self):
        for name, t in samples.MIRRORS.items():
            self.assertEqual(ctypes.alignment(t), 8, name)
            end = 0
            for field, offset, size, _, _ in samples.layout(t):
                self.assertEqual(offset, end, f"{name}.{field} follows a gap")
                end = offset + size
            self.assertEqual(end, ctypes.sizeof(t), name)

    def test_type_names_carry_a_version(self):
        self.assertEqual(State.type_name(), "r4.State.v1")
        self.assertEqual(DriverStatus.type_name(), "r4.DriverStatus.v4")
        self.assertIsNone(samples.ControllerEntry.type_name())
        self.assertIsNone(samples.SwapRecord.type_name())


class NameTest(unittest.TestCase):
    def test_names_round_trip_zero_padded(self):
        n = make_name("python-pd")
        self.assertEqual(bytes(n)[:9], b"python-pd")
        self.assertEqual(bytes(n)[9:], bytes(samples.NAME_LEN - 9))
        self.assertEqual(name_str(n), "python-pd")

    def test_empty_long_or_nul_names_are_refused(self):
        for bad in ("", "x" * 33, "a\0b"):
            with self.assertRaises(ValueError):
                make_name(bad)
        self.assertEqual(name_str(make_name("é" * 16)), "é" * 16)  # 32 bytes of UTF-8


if __name__ == "__main__":
    unittest.main()
