"""Interop: pymavlink (an independent MAVLink implementation used with PX4 SITL) against
dynland-sitl: a PX4 quadrotor, the OFFBOARD / arming handshake, a climb, telemetry rates."""

import collections
import time
import unittest

from pymavlink import mavutil

from sitl_process import Sitl

# MAVLink enums used below.
MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_PX4 = 12
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2
PX4_MAIN_MODE_OFFBOARD = 6
HOVER_THRUST = 1.0 / 1.75


class PymavlinkInterop(unittest.TestCase):
    def setUp(self):
        self.sitl = Sitl()
        self.addCleanup(self.sitl.stop)
        port = self.sitl.offboard_local_port
        self.mav = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=255, source_component=190,
            dialect="common",
        )
        self.addCleanup(self.mav.close)
        self.counts = collections.Counter()
        self.last = {}
        self.acks = []
        self.z = []
        self.stream_thrust = None
        self._next_sp = 0.0
        self._next_hb = 0.0

    # --- helpers -------------------------------------------------------------------------
    def pump(self, seconds):
        """Receives for `seconds`, sending our heartbeat at 1 Hz and setpoints at 50 Hz."""
        end = time.monotonic() + seconds
        while True:
            now = time.monotonic()
            if now >= end:
                return
            if now >= self._next_hb:
                self.mav.mav.heartbeat_send(18, 8, 0, 0, 0)  # ONBOARD_CONTROLLER, INVALID
                self._next_hb = now + 1.0
            if self.stream_thrust is not None and now >= self._next_sp:
                self.mav.mav.set_attitude_target_send(
                    0, 1, 1, 0b0000_0111, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                    self.stream_thrust,
                )
                self._next_sp = now + 0.02
            msg = self.mav.recv_match(blocking=True, timeout=0.005)
            while msg is not None:
                self.note(msg)
                msg = self.mav.recv_match(blocking=False)

    def note(self, msg):
        t = msg.get_type()
        if t == "BAD_DATA":
            return
        key = (msg.get_srcSystem(), t)
        self.counts[key] += 1
        self.last[key] = msg
        if key == (1, "COMMAND_ACK"):
            self.acks.append((msg.command, msg.result))
        if key == (1, "LOCAL_POSITION_NED"):
            self.z.append((time.monotonic(), msg.time_boot_ms, msg.z))

    def command(self, cmd, *params, timeout=3.0):
        """Sends COMMAND_LONG, returns the COMMAND_ACK result."""
        p = list(params) + [0.0] * (7 - len(params))
        n = len(self.acks)
        self.mav.mav.command_long_send(1, 1, cmd, 0, *p)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.pump(0.02)
            for c, r in self.acks[n:]:
                if c == cmd:
                    return r
        self.fail(f"no COMMAND_ACK for {cmd}")

    # --- the test ------------------------------------------------------------------------
    def test_px4_handshake_climb_and_telemetry(self):
        t_start = time.monotonic()
        self.pump(1.5)
        hb = self.last.get((1, "HEARTBEAT"))
        self.assertIsNotNone(hb, "no HEARTBEAT from system 1")
        self.assertEqual(hb.type, MAV_TYPE_QUADROTOR)
        self.assertEqual(hb.autopilot, MAV_AUTOPILOT_PX4)
        self.assertEqual(hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 0)
        self.assertIn((2, "GLOBAL_POSITION_INT"), self.counts, "no ground-vehicle fix")
        self.assertEqual(self.last[(2, "HEARTBEAT")].type, mavutil.mavlink.MAV_TYPE_GROUND_ROVER)
        # As PX4's onboard link: EXTENDED_SYS_STATE only once asked for (SET_MESSAGE_INTERVAL).
        self.assertNotIn((1, "EXTENDED_SYS_STATE"), self.counts)
        self.assertEqual(self.command(mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 245, 200_000),
                         mavutil.mavlink.MAV_RESULT_ACCEPTED)
        self.pump(0.6)
        self.assertEqual(self.last[(1, "EXTENDED_SYS_STATE")].landed_state,
                         MAV_LANDED_STATE_ON_GROUND)

        # TIMESYNC as PX4: tc1 = our clock in ns, ts1 echoed.
        self.mav.mav.timesync_send(0, 777_000)
        self.pump(0.3)
        ts = self.last.get((1, "TIMESYNC"))
        self.assertIsNotNone(ts)
        self.assertEqual(ts.ts1, 777_000)
        self.assertGreater(ts.tc1, 1_000_000_000)

        # OFFBOARD while disarmed, no stream: accepted; arming refused.
        r = self.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, PX4_MAIN_MODE_OFFBOARD, 0)
        self.assertEqual(r, MAV_RESULT_ACCEPTED)
        self.pump(1.1)
        self.assertEqual((self.last[(1, "HEARTBEAT")].custom_mode >> 16) & 0xFF,
                         PX4_MAIN_MODE_OFFBOARD)
        r = self.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.assertEqual(r, MAV_RESULT_TEMPORARILY_REJECTED)

        # Stream setpoints at 50 Hz; retry arming until accepted (PX4 needs ~1 s of stream).
        self.stream_thrust = 0.2
        t_stream = time.monotonic()
        self.pump(0.3)
        accepted_after = None
        while time.monotonic() - t_stream < 5.0:
            r = self.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if r == MAV_RESULT_ACCEPTED:
                accepted_after = time.monotonic() - t_stream
                break
            self.assertEqual(r, MAV_RESULT_TEMPORARILY_REJECTED)
            self.pump(0.2)
        self.assertIsNotNone(accepted_after, "arming never accepted")
        self.assertGreater(accepted_after, 0.8)
        self.assertLess(accepted_after, 2.0)
        print(f"\n[pymavlink] arming accepted {accepted_after:.2f} s after the stream started")
        self.pump(1.1)
        hb = self.last[(1, "HEARTBEAT")]
        self.assertNotEqual(hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 0)

        # Climb: thrust above hover; measure telemetry rates meanwhile.
        c0 = collections.Counter(self.counts)
        z0 = self.z[-1][2]
        self.stream_thrust = HOVER_THRUST + 0.12
        t0 = time.monotonic()
        self.pump(2.0)
        dt = time.monotonic() - t0
        z1 = self.z[-1][2]
        self.assertLess(z1, z0 - 0.5, f"did not climb: z {z0:.2f} -> {z1:.2f}")
        self.assertEqual(self.last[(1, "EXTENDED_SYS_STATE")].landed_state,
                         MAV_LANDED_STATE_IN_AIR)
        rates = {k[1]: (self.counts[k] - c0[k]) / dt for k in self.counts if k[0] == 1}
        print("[pymavlink] rates seen (Hz): " + ", ".join(
            f"{k} {v:.1f}" for k, v in sorted(rates.items())))
        # PX4's onboard-link defaults (not asked for here): position ~30 Hz, attitude ~50 Hz.
        self.assertGreaterEqual(rates["LOCAL_POSITION_NED"], 25)
        self.assertGreaterEqual(rates["ATTITUDE_QUATERNION"], 45)
        self.assertGreater(rates["ATTITUDE_TARGET"], 5)
        self.assertGreater(rates["EXTENDED_SYS_STATE"], 3)
        tgt = self.last[(1, "ATTITUDE_TARGET")]
        self.assertAlmostEqual(tgt.thrust, self.stream_thrust, places=3)
        # time_boot_ms advances like the wall clock (real time).
        (w0, b0, _), (w1, b1, _) = self.z[-100], self.z[-1]
        self.assertAlmostEqual((b1 - b0) / 1000.0, w1 - w0, delta=0.15)

        # Setpoints stop: PX4 leaves OFFBOARD after ~1 s (to hold).
        self.stream_thrust = None
        t_stop = time.monotonic()
        left_at = None
        while time.monotonic() - t_stop < 3.0:
            self.pump(0.05)
            mode = self.last[(1, "HEARTBEAT")].custom_mode
            if (mode >> 16) & 0xFF != PX4_MAIN_MODE_OFFBOARD:
                left_at = time.monotonic() - t_stop
                break
        self.assertIsNotNone(left_at, "did not leave OFFBOARD")
        mode = self.last[(1, "HEARTBEAT")].custom_mode
        self.assertEqual(((mode >> 16) & 0xFF, (mode >> 24) & 0xFF), (4, 3))  # AUTO.LOITER
        print(f"[pymavlink] left OFFBOARD {left_at:.2f} s after the last setpoint "
              f"(heartbeat at 1 Hz)")
        self.assertLess(time.monotonic() - t_start, 60)

        self.assertEqual(self.sitl.stop(), 0)
        self.assertEqual(self.sitl.outcome["outcome"], "interrupted")


if __name__ == "__main__":
    unittest.main()
