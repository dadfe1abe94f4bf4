"""Starts and stops `dynland-sitl` for the interop tests (not a test module itself).

The repository root comes from $DYNLAND_ROOT (set by `cargo xtask test`), else from this file's
location. The release binary is built with `cargo build --release -p dynland-sitl` if missing.
"""

import json
import os
import queue
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

ROOT = Path(os.environ.get("DYNLAND_ROOT", Path(__file__).resolve().parents[2]))
# Cargo's target directory (CARGO_TARGET_DIR, relative to the repository, when set).
TARGET = ROOT / os.environ.get("CARGO_TARGET_DIR", "target")
BINARY = TARGET / "release" / "dynland-sitl"
SCENARIO = ROOT / "params" / "scenarios" / "moving.toml"


def ensure_binary():
    """Builds the simulator if it is not there yet."""
    if not BINARY.exists():
        subprocess.run(
            ["cargo", "build", "--release", "-p", "dynland-sitl"],
            cwd=ROOT,
            check=True,
            timeout=1800,
        )
    return BINARY


def free_udp_port():
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Sitl:
    """A running simulator: `ready` is its start-up JSON (ports), `events` its later stderr
    lines. Use as a context manager; the process is always stopped on exit."""

    def __init__(self, extra_args=(), offboard_port=0, speed=1.0):
        ensure_binary()
        args = [
            str(BINARY),
            "--scenario", str(SCENARIO),
            "--json",
            "--speed", str(speed),
            "--offboard-port", str(offboard_port),
            "--offboard-local-port", "0",
            "--no-gcs",
            "--camera-port", "0",
            # Ready to arm at once: these tests check the offboard stream, not the boot checks.
            "--ready-after-s", "0",
            *extra_args,
        ]
        self.proc = subprocess.Popen(
            args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        self._lines = queue.Queue()
        self._reader = threading.Thread(target=self._read_stderr, daemon=True)
        self._reader.start()
        self.ready = None
        deadline = time.monotonic() + 30
        while self.ready is None:
            left = deadline - time.monotonic()
            if left <= 0 or self.proc.poll() is not None:
                self.stop()
                raise RuntimeError("dynland-sitl did not start")
            try:
                line = self._lines.get(timeout=min(left, 0.5))
            except queue.Empty:
                continue
            try:
                v = json.loads(line)
            except ValueError:
                continue
            if v.get("event") == "ready":
                self.ready = v
        self.outcome = None

    def _read_stderr(self):
        for line in self.proc.stderr:
            self._lines.put(line.strip())

    def events(self):
        """The JSON event lines printed so far (arming, modes, failsafes)."""
        out = []
        while True:
            try:
                line = self._lines.get_nowait()
            except queue.Empty:
                return out
            try:
                out.append(json.loads(line))
            except ValueError:
                pass

    @property
    def offboard_local_port(self):
        return self.ready["offboard_local_port"]

    def stop(self, timeout=10):
        """SIGTERM, then SIGKILL; parses the outcome JSON line. Returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=timeout)
        out = ""
        if self.proc.stdout and not self.proc.stdout.closed:
            out = self.proc.stdout.read()
            self.proc.stdout.close()
        self._reader.join(timeout=2)
        if self.proc.stderr and not self.proc.stderr.closed:
            self.proc.stderr.close()
        for line in out.splitlines():
            try:
                self.outcome = json.loads(line)
            except ValueError:
                pass
        return self.proc.returncode

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        return False
