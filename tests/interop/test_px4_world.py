"""Opt-in: real PX4 SITL firmware inside dynland's world. Skipped unless DYNLAND_PX4_DIR names a
PX4 source tree with build/px4_sitl_default (built outside this repository; see
../shared/px4-sitl/README.md).

`dynland demo --px4 DIR` starts dynland-sitl as PX4's simulator (`--px4-sim`: HIL_SENSOR,
HIL_GPS, HIL_ACTUATOR_CONTROLS over TCP in lockstep), real PX4 with dynland's airframe
(sitl/px4/22564_dynland_quad) and the app with the shipped params and the rendered camera, on
the moving scenario in the blower wind. Asserts, from the simulator's truth: landed on the moving
platform (touchdown within the deck, soft, disarmed on it); from the app: it saw the tags, ended
in Landed with evidence of being down, the landing took less than 15 s from the first detection;
from PX4: its ULog exists, it armed and disarmed, and no HIL step went unanswered for long.
Uses PX4's own ports (4560, 14540, 14550): run it on a machine where no other PX4 runs.
"""
import json
import os
import subprocess
import tempfile
import unittest
from pathlib import Path

ROOT = Path(os.environ.get("DYNLAND_ROOT", Path(__file__).resolve().parents[2]))
TARGET = ROOT / os.environ.get("CARGO_TARGET_DIR", "target")
PX4_DIR = os.environ.get("DYNLAND_PX4_DIR")
APP = TARGET / "release" / "dynland"
# Seeds of the moving scenario this test flies (held out: 1000 and up).
SEEDS = [int(s) for s in os.environ.get("DYNLAND_PX4_WORLD_SEEDS", "1003").split(",")]


@unittest.skipUnless(PX4_DIR, "set DYNLAND_PX4_DIR to a PX4 tree with build/px4_sitl_default "
                     "to fly real PX4 SITL firmware in dynland's world; skipped")
class Px4World(unittest.TestCase):
    def test_real_px4_lands_on_the_moving_platform_from_pixels(self):
        for seed in SEEDS:
            with self.subTest(seed=seed), tempfile.TemporaryDirectory() as out:
                r = subprocess.run(
                    [str(APP), "demo", "--px4", PX4_DIR, "--scenario", "moving",
                     "--seed", str(seed), "--out", out, "--json"],
                    cwd=ROOT, capture_output=True, text=True, timeout=400)
                self.assertTrue(r.stdout.strip(), f"no outcome; stderr tail:\n{r.stderr[-3000:]}")
                o = json.loads(r.stdout.strip().splitlines()[-1])
                sim = o["sim"]
                self.assertEqual(sim["outcome"], "landed",
                                 f"simulator: {json.dumps(sim)}\napp: {json.dumps(o['app']['end'])}")
                self.assertEqual(o["app"]["end"]["kind"], "landed", json.dumps(o["app"]))
                self.assertIsNotNone(o["app"]["disarm_evidence"])
                self.assertGreater(o["app"]["vision_measurements"], 0)
                self.assertIsNotNone(o["landing_time_s"])
                self.assertLess(o["landing_time_s"], 15.0)
                self.assertLess(sim["touchdown_error_m"], 0.25)
                self.assertEqual(sim["px4_missed_steps"], 0, json.dumps(sim["px4_sim"]))
                self.assertGreater(sim["px4_sim"]["actuators"], 1000)
                self.assertEqual(r.returncode, 0)
                px4 = o["px4"]
                self.assertIsNotNone(px4["ulog"], "PX4 wrote no ULog")
                console = Path(px4["console"]).read_text(errors="replace")
                self.assertIn("Simulator connected", console)
                self.assertIn("Armed by external command", console)


if __name__ == "__main__":
    unittest.main()
