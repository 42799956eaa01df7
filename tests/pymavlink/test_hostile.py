"""Hostile or broken peers: `check` against a fake autopilot written with pymavlink, and the
SITL against commands no real ground station should send."""

import json
import math
import threading
import time

from pymavlink import mavutil

from conftest import connect, falcon

M = mavutil.mavlink


class FakeAutopilot:
    """A peer on a UDP port of its own that answers as an autopilot of `autopilot` type
    would: heartbeats, every command ACKed, every parameter read answered, and 50 Hz
    telemetry whose roll is `roll` (NaN for a broken estimator)."""

    def __init__(self, autopilot=M.MAV_AUTOPILOT_PX4, mavtype=M.MAV_TYPE_QUADROTOR, roll=0.0, others=()):
        self.mav = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=1)
        self.port = self.mav.port.getsockname()[1]
        self.autopilot, self.mavtype, self.roll = autopilot, mavtype, roll
        # More autopilots on the same link, heard first: heartbeats only.
        self.others = others
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.serve, daemon=True)
        self.thread.start()

    def serve(self):
        start = time.time()
        next_heartbeat = 0.0
        while not self.stop.is_set():
            msg = self.mav.recv_match(blocking=True, timeout=0.02)
            now = time.time() - start
            ms = int(now * 1000)
            if msg is not None and msg.get_type() == "COMMAND_LONG":
                self.mav.mav.command_ack_send(msg.command, M.MAV_RESULT_ACCEPTED)
            if msg is not None and msg.get_type() == "PARAM_REQUEST_READ":
                self.mav.mav.param_value_send(msg.param_id.encode(), 1.0, M.MAV_PARAM_TYPE_REAL32, 1, 0)
            if not self.mav.clients:
                continue
            if now >= next_heartbeat:
                next_heartbeat = now + 0.5
                for system in self.others:
                    self.mav.mav.srcSystem = system
                    self.mav.mav.heartbeat_send(self.mavtype, self.autopilot, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3 << 16 | 4 << 24, M.MAV_STATE_STANDBY)
                self.mav.mav.srcSystem = 1
                self.mav.mav.heartbeat_send(self.mavtype, self.autopilot, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3 << 16 | 4 << 24, M.MAV_STATE_STANDBY)
            self.mav.mav.attitude_send(ms, self.roll, 0.0, 0.0, 0.0, 0.0, 0.0)
            self.mav.mav.local_position_ned_send(ms, 0.0, 0.0, -5.0, 0.0, 0.0, 0.0)
            self.mav.mav.attitude_target_send(ms, M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE, [1, 0, 0, 0], 0.0, 0.0, 0.0, 0.5)

    def close(self):
        self.stop.set()
        self.thread.join(timeout=5)
        self.mav.close()


def test_check_fails_on_nan_telemetry_and_names_the_field():
    peer = FakeAutopilot(roll=math.nan)
    try:
        code, out, err = falcon("--connect", f"udpout:127.0.0.1:{peer.port}", "check", "--json", "--timeout", "10", timeout=120)
    finally:
        peer.close()
    assert code == 1, (out, err)
    report = json.loads(out)
    assert report["ready"] is False
    assert any("ATTITUDE attitude is not finite" in f["text"] for f in report["findings"]), report["findings"]


def test_check_flies_the_configured_system_when_several_autopilots_speak():
    peer = FakeAutopilot(others=(2, 3))
    try:
        code, out, err = falcon("--connect", f"udpout:127.0.0.1:{peer.port}", "check", "--json", "--timeout", "10", timeout=120)
    finally:
        peer.close()
    report = json.loads(out)
    assert report["system_id"] == 1, report
    assert "several autopilots" in err, err


def test_check_names_the_heartbeat_it_heard_when_it_is_no_autopilot_it_flies():
    peer = FakeAutopilot(autopilot=M.MAV_AUTOPILOT_GENERIC)
    try:
        code, _, err = falcon("--connect", f"udpout:127.0.0.1:{peer.port}", "check", "--timeout", "3", timeout=60)
    finally:
        peer.close()
    assert code != 0
    assert "heard only" in err and "MAV_AUTOPILOT_GENERIC" in err, err


def test_sitl_denies_nan_parameters_and_keeps_its_heartbeat_rate(px4):
    link, _ = connect(px4)
    for params in [(math.nan, 1000.0), (0.0, math.nan), (0.5, 1000.0), (0.0, math.inf)]:
        assert link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, *params) == M.MAV_RESULT_DENIED, params
    # The heartbeat still comes at its own rate, not 1 MHz: counted over 2 s of vehicle
    # time read from the same stream of messages, so a machine too busy to read them all
    # as they come cannot make the count run ahead of the clock.
    start = link.vehicle_time_s()
    beats = 0
    while link.time_boot_ms / 1000.0 - start < 2.0:
        msg = link.mav.recv_match(blocking=True, timeout=1.0)
        assert msg is not None, "the SITL went quiet"
        if hasattr(msg, "time_boot_ms"):
            link.time_boot_ms = max(link.time_boot_ms, msg.time_boot_ms)
        beats += msg.get_type() == "HEARTBEAT"
    assert beats <= 4, f"{beats} heartbeats in 2 s"
