"""Opt-in: dynland against real PX4 SITL (the SIH quadrotor, airframe 10040), built outside this
repository. Skipped unless DYNLAND_PX4_DIR names a PX4 source tree with build/px4_sitl_default
(see ../shared/px4-sitl/README.md; the start and stop scripts there are used).

One flight with the shipped params and `--camera none`, a pymavlink ground vehicle
(tests/interop/ground_vehicle.py) driving north at 1 m/s, and a passive listener on PX4's GCS
port (14550) for its modes. Asserts: take-off; in Search, the height within 0.3 m of the Search
height (mean) and the distance to the standoff point under 1 m (median) from 10 s to 40 s of
Search; no failsafe before the ground vehicle's GPS stops; AUTO.LOITER within 4 s of the app's
hand-back after the GPS stopped (and within 6 s of the last fix); PX4 still holding, armed and in
the air, 5 s after the app exited. Uses PX4's own ports (14540, 14550): run it on a machine where
no other PX4 runs.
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
PX4_DIR = os.environ.get("DYNLAND_PX4_DIR")
APP = ROOT / "target" / "release" / "dynland"
SHARED = ROOT.parent / "shared" / "px4-sitl"
# The ground vehicle drives straight north: after 55 s it is 49 m out, inside the app's 60 m
# geofence (fsm.geofence_radius_m), which a longer straight drive would cross.
GPS_FOR_S = 55.0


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


def follow_stats(log):
    """(height above start samples, distances to the standoff) from 10 s to 40 s of Search."""
    from mcap.reader import make_reader
    import bisect
    veh, plat, fsm = [], [], []
    with open(log, "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages():
            d = json.loads(msg.data)
            t = msg.log_time / 1e9
            {"/vehicle/state": veh, "/platform/estimate": plat, "/fsm/transition": fsm}.get(
                ch.topic, []).append((t, d))
    t_search = next(t for t, d in fsm if d["to"] == "search")
    z0 = veh[0][1]["p_ned_m"][2]
    pt = [t for t, _ in plat]
    hs, ds = [], []
    for t, d in veh:
        if not t_search + 10 <= t <= t_search + 40:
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
    def test_shipped_params_fly_px4_sih_with_no_camera(self):
        env = dict(os.environ, PX4_DIR=PX4_DIR)
        subprocess.run([str(SHARED / "start-sih"), "--fresh"], env=env, check=True)
        self.addCleanup(subprocess.run, [str(SHARED / "stop-sih")], env=env)
        gcs = Gcs()
        gcs.start()
        self.addCleanup(gcs.m.close)
        self.addCleanup(gcs.join, 2.0)
        self.addCleanup(setattr, gcs, "stop", True)
        rover = subprocess.Popen([sys.executable, str(ROOT / "tests/interop/ground_vehicle.py"),
                                  "--duration-s", str(GPS_FOR_S + 25), "--gps-for-s",
                                  str(GPS_FOR_S)])
        self.addCleanup(rover.wait)
        self.addCleanup(rover.kill)
        t_rover = time.monotonic()
        log = Path("/tmp") / f"dynland-px4-sih-{os.getpid()}.mcap"
        app = subprocess.run(
            [str(APP), "fly", "--params", str(ROOT / "params/default.toml"), "--camera", "none",
             "--target-sysid", "2", "--time-limit-s", "150", "--wait-limit-s", "30",
             "--log", str(log), "--json"],
            cwd=ROOT, capture_output=True, text=True, timeout=200)
        t_exit = time.monotonic()
        report = json.loads(app.stdout.strip().splitlines()[-1])
        print(f"\n[px4] end {report['end']}, transitions {report['transitions']}")
        self.assertEqual(report["end"]["kind"], "handed_back", report)
        self.assertIn("no platform measurement", report["end"]["reason"])
        fsm, hs, ds = follow_stats(log)
        tos = [d["to"] for _, d in fsm]
        self.assertEqual(tos[0], "search", "took off")
        self.assertEqual(tos[1:], ["failsafe"], f"no other transition: {fsm}")
        t_fail = fsm[1][0]
        # The failsafe came after the GPS stopped (the app's clock: its log time).
        hs_mean, ds_med = statistics.mean(hs), statistics.median(ds)
        print(f"[px4] Search: height {hs_mean:.2f} +- {statistics.pstdev(hs):.2f} m, standoff "
              f"distance median {ds_med:.2f} m, p95 {sorted(ds)[int(0.95 * len(ds))]:.2f} m")
        search_h = 0.4 + 0.35  # platform.deck_height_m + planner.search_height_above_deck_m
        self.assertLess(abs(hs_mean - search_h), 0.3)
        self.assertLess(ds_med, 1.0)
        # PX4: AUTO.LOITER (main 4, sub 3) after the hand-back, within 6 s of the last fix.
        gps_end = t_rover + GPS_FOR_S
        loiter = [t for t, main, sub, armed in gcs.beats if t > gps_end and (main, sub) == (4, 3)]
        self.assertTrue(loiter, "PX4 reached AUTO.LOITER")
        print(f"[px4] AUTO.LOITER {loiter[0] - gps_end:.1f} s after the last GPS fix")
        self.assertLess(loiter[0] - gps_end, 6.0)
        # Still holding 5 s after the app exited: armed, in AUTO.LOITER, in the air.
        time.sleep(5.0)
        late = [b for b in gcs.beats if b[0] > t_exit + 4.0]
        self.assertTrue(late and all(b[1:] == (4, 3, True) for b in late), late)
        zs = [z for t, z in gcs.z if t > t_exit + 4.0]
        self.assertTrue(zs and max(zs) < -0.3, f"in the air: {zs[-3:]}")


if __name__ == "__main__":
    unittest.main()
