"""On a SITL over UDP (a real link to the daemon) the daemon waits for the pilot: it says
so, never arms or takes off, and starts only when the vehicle is switched to Offboard by
someone else, or when the ground station sets FC_ENGAGE."""

import json
import os
import subprocess

from pymavlink import mavutil

from conftest import BIN, Link

M = mavutil.mavlink
DAEMON = 191
OFFBOARD = 6 << 16


def daemon(sitl, tmp_path):
    return subprocess.Popen(
        [BIN, "--connect", f"udpout:127.0.0.1:{sitl.port}", "--data-dir", str(tmp_path / "data"), "collect", "--duration", "8", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, FALCON_LOG="warn"),
    )


def flying_sitl(sitl_factory, tmp_path):
    """A PX4 SITL whose pilot takes off at 2 s (the daemon never does)."""
    faults = tmp_path / "pilot.toml"
    faults.write_text("[pilot]\ntakeoff_at_s = 2\n")
    return sitl_factory("px4", "--faults", str(faults))


def daemon_says(gcs, words, timeout=60):
    seen = []

    def match(msg):
        if msg.get_type() == "STATUSTEXT" and msg.get_srcComponent() == DAEMON:
            seen.append(msg.text)
            return words in msg.text
        return False

    assert gcs.recv(["STATUSTEXT"], timeout=timeout, condition=match) is not None, seen


def finish(proc):
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    return json.loads(out)


def engaged_by(sitl_factory, tmp_path, hand_over):
    """The daemon on a flying SITL says what it waits for; `hand_over(gcs)` gives it the
    vehicle; then it flies chirps and finishes cleanly."""
    sitl = flying_sitl(sitl_factory, tmp_path)
    proc = daemon(sitl, tmp_path)
    try:
        gcs = Link(sitl.port)
        gcs.heartbeat()
        daemon_says(gcs, "switch to OFFBOARD")
        hand_over(gcs)
        daemon_says(gcs, "collection started")
        summary = finish(proc)
        assert summary["chirps"] >= 1, summary
    finally:
        if proc.poll() is None:
            proc.kill()


def switch_to_offboard(gcs):
    # Offboard is refused until the vehicle is up and the daemon streams its hold.
    for _ in range(60):
        gcs.heartbeat()
        gcs.mav.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
        if gcs.recv("HEARTBEAT", timeout=1, condition=lambda m: m.get_srcComponent() == 1 and m.custom_mode == OFFBOARD):
            return
    raise AssertionError("the SITL never accepted Offboard")


def set_fc_engage(gcs):
    # Once the vehicle is up; the daemon enters Offboard itself.
    gcs.recv("LOCAL_POSITION_NED", timeout=60, condition=lambda m: m.z < -3.0)
    gcs.mav.mav.param_set_send(1, DAEMON, b"FC_ENGAGE", 1.0, M.MAV_PARAM_TYPE_REAL32)
    echo = gcs.recv("PARAM_VALUE", timeout=20, condition=lambda m: m.get_srcComponent() == DAEMON and m.param_id == "FC_ENGAGE")
    assert echo is not None and echo.param_value == 1.0


def test_the_daemon_waits_and_engages_only_when_the_vehicle_is_switched_to_offboard(sitl_factory, tmp_path):
    engaged_by(sitl_factory, tmp_path, switch_to_offboard)


def test_the_ground_station_engages_the_daemon_with_fc_engage(sitl_factory, tmp_path):
    engaged_by(sitl_factory, tmp_path, set_fc_engage)
