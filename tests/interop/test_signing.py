"""Interop: MAVLink 2 signing with pymavlink (`setup_signing`, the key MAVProxy derives from a
passphrase: SHA-256) against dynland-sitl's PX4 signing emulation (`--signing-key`) and against
`dynland fly` (`app.signing_key_file`): signed messages are taken both ways, unsigned ones are
not."""

import hashlib
import json
import os
import subprocess
import tempfile
import time
import unittest
from pathlib import Path

from pymavlink import mavutil

from sitl_process import ROOT, TARGET, Sitl, free_udp_port

PASSPHRASE = "dynland interop passphrase"
KEY = hashlib.sha256(PASSPHRASE.encode("ascii")).digest()  # MAVProxy's `signing setup`
CMD_SET_MESSAGE_INTERVAL = 511


def write_key(directory, text):
    path = Path(directory) / "fleet.key"
    path.write_text(text + "\n")
    return path


def connect(url, system, component):
    """A pymavlink connection speaking MAVLink 2 (pymavlink picks its v2.0 dialect, which
    signing needs, only with $MAVLINK20 set when the connection is made; restored after)."""
    old = os.environ.get("MAVLINK20")
    os.environ["MAVLINK20"] = "1"
    try:
        return mavutil.mavlink_connection(url, source_system=system, source_component=component,
                                          dialect="common")
    finally:
        if old is None:
            del os.environ["MAVLINK20"]
        else:
            os.environ["MAVLINK20"] = old


def signed(msg):
    return bool(getattr(msg, "_signed", False))


class SitlSigning(unittest.TestCase):
    """pymavlink as a ground station talking to the simulated PX4 with signing on."""

    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.addCleanup(self.tmp.cleanup)
        # The simulator gets the passphrase; pymavlink the raw key: the same key.
        key = write_key(self.tmp.name, PASSPHRASE)
        self.sitl = Sitl(extra_args=["--signing-key", str(key)])
        self.addCleanup(self.sitl.stop)
        self.assertTrue(self.sitl.ready["signing"])
        self.mav = connect(f"udpout:127.0.0.1:{self.sitl.offboard_local_port}", 255, 190)
        self.assertTrue(self.mav.mavlink20())
        self.addCleanup(self.mav.close)
        self.mav.setup_signing(KEY, sign_outgoing=True, link_id=3)

    def acks_for(self, seconds, command):
        """COMMAND_ACK results for `command` seen within `seconds` (heartbeats sent at 5 Hz)."""
        out, end, next_hb = [], time.monotonic() + seconds, 0.0
        while time.monotonic() < end:
            if time.monotonic() >= next_hb:
                self.mav.mav.heartbeat_send(6, 8, 0, 0, 0)
                next_hb = time.monotonic() + 0.2
            m = self.mav.recv_match(blocking=True, timeout=0.05)
            if m is not None and m.get_type() == "COMMAND_ACK" and m.command == command:
                self.assertTrue(signed(m), "the ACK is signed")
                out.append(m.result)
        return out

    def test_signed_both_ways_and_unsigned_commands_ignored(self):
        # Given pymavlink signing with the key: the simulator's HEARTBEATs arrive signed and
        # pass pymavlink's verification (it drops unsigned ones when signing is set up).
        hb = None
        end = time.monotonic() + 5
        while hb is None and time.monotonic() < end:
            self.mav.mav.heartbeat_send(6, 8, 0, 0, 0)
            hb = self.mav.recv_match(type="HEARTBEAT", blocking=True, timeout=0.3)
            if hb is not None and hb.get_srcSystem() != 1:
                hb = None
        self.assertIsNotNone(hb, "no signed HEARTBEAT from the simulated PX4")
        self.assertTrue(signed(hb))
        # A signed command is taken and answered.
        self.mav.mav.command_long_send(1, 1, CMD_SET_MESSAGE_INTERVAL, 0, 245, 200_000, 0, 0, 0, 0, 0)
        self.assertIn(mavutil.mavlink.MAV_RESULT_ACCEPTED,
                      self.acks_for(1.5, CMD_SET_MESSAGE_INTERVAL))
        # The same command unsigned: ignored (no answer), as PX4 with signing on.
        self.mav.mav.signing.sign_outgoing = False
        self.mav.mav.command_long_send(1, 1, CMD_SET_MESSAGE_INTERVAL, 0, 245, 100_000, 0, 0, 0, 0, 0)
        self.assertEqual(self.acks_for(1.5, CMD_SET_MESSAGE_INTERVAL), [])
        # Signed again: answered again.
        self.mav.mav.signing.sign_outgoing = True
        self.mav.mav.command_long_send(1, 1, CMD_SET_MESSAGE_INTERVAL, 0, 245, 100_000, 0, 0, 0, 0, 0)
        self.assertIn(mavutil.mavlink.MAV_RESULT_ACCEPTED,
                      self.acks_for(1.5, CMD_SET_MESSAGE_INTERVAL))


class FlySigning(unittest.TestCase):
    """pymavlink as the autopilot (system 1) of `dynland fly` with signing on."""

    def test_app_takes_signed_autopilot_messages_signs_its_own_and_counts_unsigned(self):
        app_bin = TARGET / "release" / "dynland"
        if not app_bin.exists():
            subprocess.run(["cargo", "build", "--release", "-p", "dynland", "--bin", "dynland"],
                           cwd=ROOT, check=True, timeout=1800)
        tmp = tempfile.TemporaryDirectory()
        self.addCleanup(tmp.cleanup)
        key = write_key(tmp.name, KEY.hex())  # the raw key as 64 hex digits
        text = (ROOT / "params" / "default.toml").read_text()
        text = text.replace('signing_key_file = ""', f'signing_key_file = {json.dumps(str(key))}', 1)
        params = Path(tmp.name) / "params.toml"
        params.write_text(text)
        port = free_udp_port()
        app = subprocess.Popen(
            [str(app_bin), "fly", "--params", str(params), "--autopilot", f"udpin:127.0.0.1:{port}",
             "--camera", "none", "--log", str(Path(tmp.name) / "f.mcap"), "--wait-limit-s", "6",
             "--json"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        )
        self.addCleanup(lambda: app.poll() is None and app.kill())
        ap = connect(f"udpout:127.0.0.1:{port}", 1, 1)
        self.addCleanup(ap.close)
        ap.setup_signing(KEY, sign_outgoing=True, link_id=1)
        impostor = connect(f"udpout:127.0.0.1:{port}", 1, 1)
        self.addCleanup(impostor.close)
        from_app, unsigned_sent = [], 0
        end = time.monotonic() + 4
        while time.monotonic() < end:
            # A PX4 quadrotor in POSCTL, not ready (UNINIT): the app waits and answers.
            ap.mav.heartbeat_send(2, 12, 1, 3 << 16, 0)
            impostor.mav.heartbeat_send(2, 12, 1, 3 << 16, 0)
            unsigned_sent += 1
            t = time.monotonic() + 0.2
            while time.monotonic() < t:
                m = ap.recv_match(blocking=True, timeout=0.05)
                if m is not None and m.get_type() != "BAD_DATA" and m.get_srcSystem() == 1 \
                        and m.get_srcComponent() == 191:
                    from_app.append(m)
        out, _ = app.communicate(timeout=30)
        report = json.loads(out.strip().splitlines()[-1])
        # The app's messages passed pymavlink's verification, all of them signed.
        self.assertTrue(from_app, "nothing signed from the app")
        self.assertTrue(all(signed(m) for m in from_app))
        self.assertIn("HEARTBEAT", {m.get_type() for m in from_app})
        # The signed autopilot was heard (the app answered it); the unsigned impostor counted.
        link = report["link"]
        self.assertGreaterEqual(link["unsigned_rejected"], unsigned_sent - 2, link)
        self.assertEqual(link["bad_signature"], 0, link)
        self.assertGreater(link["messages"], 5, link)


if __name__ == "__main__":
    unittest.main()
