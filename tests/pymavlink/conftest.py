"""Fixtures: a running `falcon-companion sim` on a free UDP port, and a pymavlink link to it."""

import os
import subprocess
import time

import pytest

# MAVLink 2, as the SITL speaks it (pymavlink picks the protocol at import time).
os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

BIN = os.environ.get("FALCON_BIN", os.path.join(os.path.dirname(__file__), "..", "..", "target", "debug", "falcon-companion"))
# Vehicle seconds per wall second: fast enough to keep the suite short, slow enough that a
# busy 2-core CI machine keeps up with the real-time pacing.
SPEED = 2.0


class Sitl:
    def __init__(self, autopilot, extra=()):
        args = [BIN, "sim", "--listen", "udpin:127.0.0.1:0", "--autopilot", autopilot, "--speed", str(SPEED), "--seed", "1", *extra]
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        first = self.proc.stdout.readline()
        if "listening on" not in first:
            self.proc.kill()
            raise RuntimeError(f"sim did not start: {first!r} {self.proc.stderr.read()}")
        self.address = first.split("listening on ")[1].split()[0]
        self.port = int(self.address.rsplit(":", 1)[1])

    def stop(self):
        self.proc.terminate()
        try:
            out, _ = self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        return self.proc.returncode, out


class Link:
    """A pymavlink connection that keeps the vehicle's clock from every message it sees."""

    def __init__(self, port):
        self.mav = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)
        self.time_boot_ms = 0

    def heartbeat(self):
        self.mav.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def recv(self, types=None, timeout=5.0, condition=None):
        deadline = time.time() + timeout
        while time.time() < deadline:
            msg = self.mav.recv_match(type=types, blocking=True, timeout=0.1)
            if msg is None:
                continue
            if hasattr(msg, "time_boot_ms"):
                self.time_boot_ms = max(self.time_boot_ms, msg.time_boot_ms)
            if condition is None or condition(msg):
                return msg
        return None

    def vehicle_time_s(self):
        """The latest vehicle time seen, after draining what has already arrived."""
        while True:
            msg = self.mav.recv_match(blocking=False)
            if msg is None:
                break
            if hasattr(msg, "time_boot_ms"):
                self.time_boot_ms = max(self.time_boot_ms, msg.time_boot_ms)
        return self.time_boot_ms / 1000.0

    def command(self, command, *params, timeout=5.0):
        params = list(params) + [0.0] * (7 - len(params))
        self.mav.mav.command_long_send(1, 1, command, 0, *params)
        ack = self.recv("COMMAND_ACK", timeout=timeout, condition=lambda m: m.command == command)
        assert ack is not None, f"no COMMAND_ACK for command {command}"
        return ack.result

    def wait_vehicle_time(self, seconds):
        start = self.vehicle_time_s()
        while self.vehicle_time_s() - start < seconds:
            self.recv(timeout=0.2)


@pytest.fixture
def px4():
    sitl = Sitl("px4")
    yield sitl
    sitl.stop()


@pytest.fixture
def ardupilot():
    sitl = Sitl("ardupilot")
    yield sitl
    sitl.stop()


@pytest.fixture
def sitl_factory():
    started = []

    def start(autopilot, *extra):
        sitl = Sitl(autopilot, extra)
        started.append(sitl)
        return sitl

    yield start
    for sitl in started:
        sitl.stop()


def connect(sitl):
    link = Link(sitl.port)
    link.heartbeat()
    hb = link.recv("HEARTBEAT", timeout=10)
    assert hb is not None, "no heartbeat from the SITL"
    return link, hb


def free_udp_port():
    """A UDP port nobody holds right now, for programs (MAVProxy) that cannot bind port 0."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def falcon(*args, timeout=60):
    """Runs the daemon's command line; returns (exit code, stdout, stderr)."""
    env = dict(os.environ, FALCON_LOG="warn")
    done = subprocess.run([BIN, *args], capture_output=True, text=True, timeout=timeout, env=env)
    return done.returncode, done.stdout, done.stderr
