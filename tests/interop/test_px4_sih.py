"""Opt-in: dynland against real PX4 SITL (the SIH quadrotor, airframe 10040), built outside this
repository. Skipped unless DYNLAND_PX4_DIR names a PX4 source tree with build/px4_sitl_default
(see ../shared/px4-sitl/README.md; the start and stop scripts there are used).

Two flights with the shipped params and `--camera none`, a pymavlink ground vehicle
(tests/interop/ground_vehicle.py) and a passive listener on PX4's GCS port (14550) for its modes:
1. The ground vehicle circles (radius 15 m at 1 m/s, inside the app's 60 m geofence) for 110 s.
   Asserts: take-off; in Search, the height within 0.3 m of the Search height (mean) and the
   distance to the standoff point within 1 m for 60 s (95 % of the samples from 10 s to 70 s of
   Search); no failsafe for 90 s of Search, until the GPS stops; AUTO.LOITER within 4 s of the
   ground vehicle's last GPS fix; PX4 still holding, armed, in the air, 5 s after
   the app exited.
2. SIGINT to the app 30 s into the flight: PX4 in AUTO.LOITER within 4 s, still holding (armed,
   in the air) 5 s after the app exited.
Uses PX4's own ports (14540, 14550): run it on a machine where no other PX4 runs.
"""
import json
import math
import os
import socket
import statistics
import subprocess
import sys
import threading
import time
import unittest
from pathlib import Path

ROOT = Path(os.environ.get("DYNLAND_ROOT", Path(__file__).resolve().parents[2]))
# Cargo's target directory (CARGO_TARGET_DIR, relative to the repository, when set).
TARGET = ROOT / os.environ.get("CARGO_TARGET_DIR", "target")
PX4_DIR = os.environ.get("DYNLAND_PX4_DIR")
# Another params file to fly (default: the shipped params/default.toml).
PARAMS = Path(os.environ.get("DYNLAND_PX4_PARAMS", ROOT / "params" / "default.toml"))
APP = TARGET / "release" / "dynland"
SHARED = ROOT.parent / "shared" / "px4-sitl"
# Flight 1: the ground vehicle circles (radius 15 m: at most 31 m from home, inside the app's
# 60 m geofence, fsm.geofence_radius_m); Search starts about 15 s after the ground vehicle, so
# 110 s of GPS leave more than 90 s of Search.
GPS_FOR_S = 110.0
CIRCLE_R_M = 15.0
# Flight 2: SIGINT this long after the app starts.
SIGINT_AFTER_S = 30.0


class Gcs(threading.Thread):
    """Passive listener on 127.0.0.1:14550: PX4's HEARTBEATs (mode, armed) and positions."""

    def __init__(self):
        super().__init__(daemon=True)
        from pymavlink import mavutil
        self.m = mavutil.mavlink_connection("udpin:127.0.0.1:14550", source_system=250)
        self.beats = []  # (wall s, main mode, sub mode, armed)
        self.z = []  # (wall s, z NED m)
        self.stop = False

    def run(self):
        while not self.stop:
            msg = self.m.recv_match(blocking=True, timeout=0.5)
            if msg is None or msg.get_srcSystem() != 1:
                continue
            t = time.monotonic()
            if msg.get_type() == "HEARTBEAT":
                cm = msg.custom_mode
                self.beats.append((t, (cm >> 16) & 0xFF, (cm >> 24) & 0xFF,
                                   bool(msg.base_mode & 128)))
            elif msg.get_type() == "LOCAL_POSITION_NED":
                self.z.append((t, msg.z))


def load_params(path):
    """The params file at `path` as a dict, its `base` chain merged under it (as dynland does)."""
    import tomllib
    with open(path, "rb") as f:
        top = tomllib.load(f)
    base = top.pop("base", None)
    merged = load_params(Path(path).parent / base) if base else {}
    for key, value in top.items():
        if isinstance(value, dict):
            merged.setdefault(key, {}).update(value)
        else:
            merged[key] = value
    return merged


def search_height_m(params):
    """The height above the take-off ground that Search flies without a tag: the params file's
    deck height, the Search height above it, and the margin of the deck height's prior sigma."""
    pf, pl = params["platform"], params["planner"]
    return (pf["deck_height_m"] + pl["search_height_above_deck_m"]
            + pl["search_height_margin_sigma"] * pf["deck_height_prior_sigma_m"])


def follow_stats(log, from_s=10.0, to_s=70.0):
    """(FSM transitions, height above the ground at arming samples, distances to the standoff)
    from `from_s` to `to_s` of Search (the app's log: its vehicle state and platform estimate)."""
    from mcap.reader import make_reader
    import bisect
    veh, plat, fsm, events = [], [], [], []
    with open(log, "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages():
            d = json.loads(msg.data)
            t = msg.log_time / 1e9
            {"/vehicle/state": veh, "/platform/estimate": plat, "/fsm/transition": fsm,
             "/app/event": events}.get(ch.topic, []).append((t, d))
    t_search = next(t for t, d in fsm if d["to"] == "search")
    # The ground: PX4's z when the app armed (EKF2 re-bases its height after boot, so the first
    # state the app heard can be decimetres off the ground the vehicle stands on).
    t_armed = next(t for t, d in events if "armed in OFFBOARD" in json.dumps(d))
    z0 = [d for t, d in veh if t <= t_armed][-1]["p_ned_m"][2]
    pt = [t for t, _ in plat]
    hs, ds = [], []
    for t, d in veh:
        if not t_search + from_s <= t <= t_search + to_s:
            continue
        i = min(bisect.bisect_left(pt, t), len(plat) - 1)
        p = plat[i][1]
        x, y, z = d["p_ned_m"]
        h = p["heading_rad"]
        dn, de = x - p["p_ne_m"][0], y - p["p_ne_m"][1]
        fwd = math.cos(h) * dn + math.sin(h) * de
        right = -math.sin(h) * dn + math.cos(h) * de
        hs.append(-(z - z0))
        ds.append(math.hypot(fwd + 2.0, right))
    return fsm, hs, ds


@unittest.skipUnless(PX4_DIR, "set DYNLAND_PX4_DIR to a PX4 tree with build/px4_sitl_default "
                     "to fly real PX4 SITL (SIH); skipped")
class Px4Sih(unittest.TestCase):
    def start(self, rover_args):
        """PX4 SIH (fresh), the GCS listener, the ground vehicle; returns (gcs, rover start)."""
        env = dict(os.environ, PX4_DIR=PX4_DIR)
        subprocess.run([str(SHARED / "start-sih"), "--fresh"], env=env, check=True)
        self.addCleanup(subprocess.run, [str(SHARED / "stop-sih")], env=env)
        gcs = Gcs()
        gcs.start()
        self.addCleanup(gcs.m.close)
        self.addCleanup(gcs.join, 2.0)
        self.addCleanup(setattr, gcs, "stop", True)
        rover = subprocess.Popen([sys.executable, str(ROOT / "tests/interop/ground_vehicle.py"),
                                  *rover_args])
        self.addCleanup(rover.wait)
        self.addCleanup(rover.kill)
        return gcs, time.monotonic()

    def assert_holding_after(self, gcs, t_exit):
        """PX4 5 s after the app exited: every HEARTBEAT from 4 s on in AUTO.LOITER, armed, and
        the vehicle in the air."""
        time.sleep(5.0)
        late = [b for b in gcs.beats if b[0] > t_exit + 4.0]
        self.assertTrue(late and all(b[1:] == (4, 3, True) for b in late), late)
        zs = [z for t, z in gcs.z if t > t_exit + 4.0]
        self.assertTrue(zs and max(zs) < -0.3, f"in the air: {zs[-3:]}")

    def app_args(self, log):
        return [str(APP), "fly", "--params", str(PARAMS), "--camera",
                "none", "--target-sysid", "2", "--time-limit-s", "200", "--wait-limit-s", "30",
                "--log", str(log), "--json"]

    def test_shipped_params_follow_90_s_then_hand_back_on_gps_loss(self):
        gcs, t_rover = self.start(["--duration-s", str(GPS_FOR_S + 30), "--gps-for-s",
                                   str(GPS_FOR_S), "--circle-radius-m", str(CIRCLE_R_M)])
        log = Path("/tmp") / f"dynland-px4-sih-{os.getpid()}-follow.mcap"
        app = subprocess.run(self.app_args(log), cwd=ROOT, capture_output=True, text=True,
                             timeout=260)
        t_exit = time.monotonic()
        report = json.loads(app.stdout.strip().splitlines()[-1])
        print(f"\n[px4] end {report['end']}, transitions {report['transitions']}")
        self.assertEqual(report["end"]["kind"], "handed_back", report)
        self.assertIn("no platform measurement", report["end"]["reason"])
        fsm, hs, ds = follow_stats(log, 10.0, 70.0)
        tos = [d["to"] for _, d in fsm]
        self.assertEqual(tos[0], "search", "took off")
        self.assertEqual(tos[1:], ["failsafe"], f"no other transition: {fsm}")
        search_for = fsm[1][0] - fsm[0][0]
        print(f"[px4] Search for {search_for:.1f} s before the failsafe (GPS stopped)")
        self.assertGreater(search_for, 90.0, "no failsafe for 90 s")
        hs_mean, ds_med = statistics.mean(hs), statistics.median(ds)
        ds_p95 = sorted(ds)[int(0.95 * len(ds))]
        print(f"[px4] Search 10-70 s: height {hs_mean:.2f} +- {statistics.pstdev(hs):.2f} m, "
              f"standoff distance median {ds_med:.2f} m, p95 {ds_p95:.2f} m, max {max(ds):.2f} m")
        search_h = search_height_m(load_params(PARAMS))
        print(f"[px4] Search height {search_h:.2f} m above the take-off ground (params)")
        self.assertLess(abs(hs_mean - search_h), 0.3)
        self.assertLess(ds_p95, 1.0)
        # PX4: AUTO.LOITER (main 4, sub 3) after the hand-back, within 4 s of the last fix.
        gps_end = t_rover + GPS_FOR_S
        loiter = [t for t, main, sub, armed in gcs.beats if t > gps_end and (main, sub) == (4, 3)]
        seen = sorted({(main, sub, armed) for t, main, sub, armed in gcs.beats if t > gps_end})
        self.assertTrue(loiter, f"PX4 reached AUTO.LOITER; after the last fix it sent (main, sub, "
                                f"armed) {seen} in {len(gcs.beats)} heartbeats")
        print(f"[px4] AUTO.LOITER {loiter[0] - gps_end:.1f} s after the last GPS fix")
        self.assertLess(loiter[0] - gps_end, 4.0)
        self.assert_holding_after(gcs, t_exit)

    def test_sigint_hands_back_and_px4_holds(self):
        gcs, _ = self.start(["--duration-s", "90"])
        log = Path("/tmp") / f"dynland-px4-sih-{os.getpid()}-sigint.mcap"
        app = subprocess.Popen(self.app_args(log), cwd=ROOT, stdout=subprocess.PIPE, text=True)
        self.addCleanup(app.kill)
        time.sleep(SIGINT_AFTER_S)
        t_int = time.monotonic()
        app.send_signal(2)
        out, _ = app.communicate(timeout=30)
        t_exit = time.monotonic()
        report = json.loads(out.strip().splitlines()[-1])
        print(f"\n[px4] end {report['end']}, exit after {t_exit - t_int:.2f} s")
        self.assertEqual(report["end"]["kind"], "handed_back", report)
        self.assertIn("SIGINT", report["end"]["reason"])
        loiter = [t for t, main, sub, armed in gcs.beats if t > t_int and (main, sub) == (4, 3)]
        self.assertTrue(loiter, "PX4 reached AUTO.LOITER")
        print(f"[px4] AUTO.LOITER {loiter[0] - t_int:.1f} s after SIGINT")
        self.assertLess(loiter[0] - t_int, 4.0)
        self.assert_holding_after(gcs, t_exit)


if __name__ == "__main__":
    unittest.main()
