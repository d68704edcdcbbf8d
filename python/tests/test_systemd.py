"""READY=1 and STOPPING=1 reach the socket systemd names in NOTIFY_SOCKET."""

import os
import socket
import tempfile
import unittest
from unittest import mock

from r4_client import systemd


class NotifyTest(unittest.TestCase):
    def test_states_reach_the_notify_socket(self):
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "notify")
            with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
                s.bind(path)
                with mock.patch.dict(os.environ, {"NOTIFY_SOCKET": path}):
                    self.assertTrue(systemd.notify("READY=1"))
                    self.assertTrue(systemd.notify("STOPPING=1"))
                self.assertEqual(s.recv(64), b"READY=1")
                self.assertEqual(s.recv(64), b"STOPPING=1")

    def test_without_systemd_nothing_is_sent(self):
        with mock.patch.dict(os.environ, {}, clear=True):
            self.assertFalse(systemd.notify("READY=1"))


if __name__ == "__main__":
    unittest.main()
