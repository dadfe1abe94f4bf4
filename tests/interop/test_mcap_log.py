"""Interop: the app's flight log (MCAP, JSON messages with JSON schemas) read by the independent
`mcap` Python package. The log comes from a real flight: `dynland demo --scenario static --json`
(real time, about 15 s), with the app built first if it is missing."""

import json
import math
import os
import subprocess
import tempfile
import unittest
from pathlib import Path

from mcap.reader import make_reader

ROOT = Path(os.environ.get("DYNLAND_ROOT", Path(__file__).resolve().parents[2]))
# Cargo's target directory (CARGO_TARGET_DIR, relative to the repository, when set).
TARGET = ROOT / os.environ.get("CARGO_TARGET_DIR", "target")
APP = TARGET / "release" / "dynland"
SITL = TARGET / "release" / "dynland-sitl"

CHANNELS = [
    "/vehicle/state",
    "/plan/reference",
    "/plan/replan",
    "/platform/estimate",
    "/platform/measurement",
    "/fsm/transition",
    "/control/setpoint",
    "/app/event",
]


def ensure_binaries():
    """Builds the app and the simulator if either is missing."""
    if not (APP.exists() and SITL.exists()):
        subprocess.run(
            ["cargo", "build", "--release", "-p", "dynland", "-p", "dynland-sitl"],
            cwd=ROOT,
            check=True,
            timeout=1800,
        )


class McapLogTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        ensure_binaries()
        cls.tmp = tempfile.TemporaryDirectory(prefix="dynland-mcap-")
        out = subprocess.run(
            [str(APP), "demo", "--scenario", "static", "--json", "--out", cls.tmp.name],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            timeout=180,
        )
        # Exit 0 (landed) or 1 (not landed): either way there is a log to read.
        if out.returncode not in (0, 1):
            raise RuntimeError(f"dynland demo exited with {out.returncode}")
        cls.outcome = json.loads(out.stdout)
        cls.log = Path(cls.outcome["log"])
        cls.messages = {}
        with open(cls.log, "rb") as f:
            reader = make_reader(f)
            cls.summary = reader.get_summary()
            for schema, channel, message in reader.iter_messages():
                cls.messages.setdefault(channel.topic, []).append(
                    (message.log_time, json.loads(message.data))
                )

    @classmethod
    def tearDownClass(cls):
        cls.tmp.cleanup()

    def test_channels_are_json_with_json_schemas(self):
        self.assertIsNotNone(self.summary, "no summary section: the log was not finished")
        by_topic = {c.topic: c for c in self.summary.channels.values()}
        for topic in CHANNELS:
            with self.subTest(topic=topic):
                self.assertIn(topic, by_topic)
                ch = by_topic[topic]
                self.assertEqual(ch.message_encoding, "json")
                schema = self.summary.schemas[ch.schema_id]
                self.assertEqual(schema.encoding, "jsonschema")
                self.assertIsInstance(json.loads(schema.data), dict)
                self.assertTrue(self.messages.get(topic), f"no messages on {topic}")

    def test_vehicle_states_are_finite_and_at_telemetry_rate(self):
        states = self.messages["/vehicle/state"]
        # 50 Hz LOCAL_POSITION_NED over a flight of several seconds.
        self.assertGreater(len(states), 200)
        for _, s in states:
            for v in s["p_ned_m"] + s["v_ned_mps"] + s["q_ned_frd_wxyz"]:
                self.assertTrue(math.isfinite(v), s)
            q = s["q_ned_frd_wxyz"]
            self.assertAlmostEqual(sum(x * x for x in q), 1.0, delta=1e-3)
        times = [t for t, _ in states]
        self.assertEqual(times, sorted(times), "vehicle states out of time order")
        # The vehicle climbed: Stand By takes it to the paper's start height (1.3 m).
        self.assertLess(min(s["p_ned_m"][2] for _, s in states), -1.0)

    def test_fsm_goes_stand_by_to_landing_and_ends(self):
        tr = [(m["from"], m["to"]) for _, m in self.messages["/fsm/transition"]]
        # Stand By leaves for Search, or straight for Landing when the tag is already in view.
        self.assertEqual(tr[0][0], "stand_by", tr)
        self.assertIn(tr[0][1], ("search", "landing"), tr)
        self.assertTrue(any(to == "landing" for _, to in tr), tr)
        if self.outcome["landed"]:
            self.assertEqual(tr[-1], ("landing", "end"))
        for _, m in self.messages["/fsm/transition"]:
            self.assertTrue(m["reason"], m)

    def test_platform_estimate_has_a_covariance_near_the_static_platform(self):
        est = self.messages["/platform/estimate"]
        last = est[-1][1]
        cov = last["cov_p_m2"]  # [pnn, pne, pee]
        self.assertGreater(cov[0], 0.0)
        self.assertGreater(cov[2], 0.0)
        self.assertGreaterEqual(cov[0] * cov[2] - cov[1] ** 2, 0.0)
        # The static scenario's platform does not move.
        self.assertLess(abs(last["speed_mps"]), 0.5)

    def test_setpoints_are_normalised_and_events_name_the_handshake(self):
        for _, sp in self.messages["/control/setpoint"]:
            self.assertGreaterEqual(sp["thrust_norm"], 0.0)
            self.assertLessEqual(sp["thrust_norm"], 1.0)
        kinds = {m["kind"] for _, m in self.messages["/app/event"]}
        self.assertIn("handshake", kinds)


if __name__ == "__main__":
    unittest.main()
