"""The daemon against `falcon-companion sim` over UDP, directly and through MAVProxy."""

import json
import os
import shutil
import subprocess
import time

import pytest
from pymavlink import mavutil

from conftest import falcon, free_udp_port

M = mavutil.mavlink
MAVPROXY = shutil.which("mavproxy.py") or os.path.join(os.path.dirname(os.sys.executable), "mavproxy.py")


def test_check_reports_a_ready_px4_over_udp(px4):
    code, out, err = falcon("--connect", f"udpout:127.0.0.1:{px4.port}", "check", "--json")
    assert code == 0, err
    report = json.loads(out)
    assert report["autopilot"] == "px4"
    assert report["ready"] is True
    assert report["message_rates_hz"]["attitude_target"] >= 20


def test_check_tells_ardupilot_users_to_set_guid_options(ardupilot):
    code, out, err = falcon("--connect", f"udpout:127.0.0.1:{ardupilot.port}", "check", "--json")
    assert code == 1
    report = json.loads(out)
    assert report["autopilot"] == "ardupilot"
    assert report["ready"] is False
    assert any("GUID_OPTIONS" in f["text"] and f["severity"] == "error" for f in report["findings"]), report["findings"]
    assert "not ready" in err


def test_daemon_tlog_replays_in_pymavlink_with_every_message_intact(px4, tmp_path):
    code, _, err = falcon("--connect", f"udpout:127.0.0.1:{px4.port}", "--data-dir", str(tmp_path), "check")
    assert code == 0, err
    tlogs = sorted(tmp_path.glob("link-*.tlog"))
    assert len(tlogs) == 1, tlogs
    replay = mavutil.mavlink_connection(str(tlogs[0]))
    counts = {}
    ours = 0
    last_stamp = 0
    while True:
        msg = replay.recv_match()
        if msg is None:
            break
        assert msg.get_type() != "BAD_DATA", msg
        counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
        assert msg._timestamp >= last_stamp - 1e-3, "timestamps go forward"
        last_stamp = msg._timestamp
        if msg.get_srcComponent() == 191:
            ours += 1
            if msg.get_type() == "HEARTBEAT":
                assert msg.type == M.MAV_TYPE_ONBOARD_CONTROLLER
    assert ours > 0, "the daemon's own frames are recorded"
    assert counts.get("COMMAND_LONG", 0) == counts.get("COMMAND_ACK", 0) >= 3, counts
    assert counts.get("PARAM_VALUE", 0) >= 2
    assert counts.get("ATTITUDE_QUATERNION", 0) > 50
    assert replay.mav.total_receive_errors == 0


@pytest.mark.skipif(not os.path.exists(MAVPROXY), reason="MAVProxy is installed by scripts/test")
def test_check_works_through_a_mavproxy_relay(px4, tmp_path):
    out_port = free_udp_port()
    relay = subprocess.Popen(
        [MAVPROXY, "--master", f"udpout:127.0.0.1:{px4.port}", "--out", f"udpin:127.0.0.1:{out_port}", "--daemon", "--non-interactive", "--state-basedir", str(tmp_path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        cwd=tmp_path,
    )
    try:
        code, out, err = falcon("--connect", f"udpout:127.0.0.1:{out_port}", "check", "--json", "--timeout", "20")
        assert code == 0, err
        report = json.loads(out)
        assert report["autopilot"] == "px4" and report["ready"] is True
    finally:
        relay.terminate()
        try:
            relay.wait(timeout=10)
        except subprocess.TimeoutExpired:
            relay.kill()
