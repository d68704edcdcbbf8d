"""The environment contract with r4-controller: parsed, checked, and clear when missing."""

import json
import unittest

from r4_client.env import EnvError, from_environment

ROBOT = {
    "geometry": {"r_b": 0.135, "r_tp": 0.05, "l": 0.2, "forearm": 0.53},
    "m_tot": 0.625,
    "i_tot": 0.012,
    "torque_nm": 127.0,
    "dt_s": 1e-4,
}


def environ(**over):
    e = {
        "R4_NAMESPACE": "lab",
        "R4_CONTROLLER": "python-pd",
        "R4_DT": "0.0001",
        "R4_POLL_US": "150",
        "R4_LOCKSTEP_TIMEOUT_MS": "10000",
        "R4_ROBOT_JSON": json.dumps(ROBOT),
        "R4_PARAMS_JSON": json.dumps({"kp": 8000.0, "kd": 40}),
    }
    e.update(over)
    return {k: v for k, v in e.items() if v is not None}


class EnvTest(unittest.TestCase):
    def test_the_contract_is_read_whole(self):
        c = from_environment([], environ())
        self.assertEqual((c.namespace, c.name, c.dt, c.poll_us), ("lab", "python-pd", 1e-4, 150))
        self.assertEqual(c.lockstep_timeout_ms, 10000)
        self.assertEqual(c.robot.geometry.forearm, 0.53)
        self.assertEqual(c.param("kd"), 40.0)

    def test_the_command_line_overrides_namespace_and_name(self):
        c = from_environment(["--namespace", "sim2", "--name", "other", "--gain", "3"], environ())
        self.assertEqual((c.namespace, c.name), ("sim2", "other"))
        self.assertEqual(c.rest, ("--gain", "3"))

    def test_the_namespace_defaults_to_r4(self):
        self.assertEqual(from_environment([], environ(R4_NAMESPACE=None)).namespace, "r4")

    def test_missing_variables_are_all_named_with_how_to_start_it(self):
        with self.assertRaises(EnvError) as e:
            from_environment([], {})
        text = str(e.exception)
        for var in ("R4_CONTROLLER", "R4_DT", "R4_ROBOT_JSON", "R4_PARAMS_JSON"):
            self.assertIn(var, text)
        self.assertIn("r4-controller --name NAME", text)

    def test_bad_values_name_the_variable_and_key(self):
        cases = [
            (dict(R4_DT="fast"), "R4_DT"),
            (dict(R4_DT="0.001"), "dt_s"),
            (dict(R4_ROBOT_JSON="{"), "R4_ROBOT_JSON is not JSON"),
            (dict(R4_ROBOT_JSON=json.dumps({**ROBOT, "m_tot": None})), "m_tot"),
            (dict(R4_PARAMS_JSON="[1]"), "R4_PARAMS_JSON must be a JSON object"),
            (dict(R4_NAMESPACE="a/b"), "namespace"),
        ]
        for over, words in cases:
            with self.assertRaises(EnvError, msg=str(over)) as e:
                from_environment([], environ(**over))
            self.assertIn(words, str(e.exception))

    def test_a_missing_gain_is_named(self):
        c = from_environment([], environ())
        with self.assertRaises(EnvError) as e:
            c.param("k_ffc")
        self.assertIn("k_ffc", str(e.exception))
        self.assertIn("kd, kp", str(e.exception))


if __name__ == "__main__":
    unittest.main()
