"""A ground station's view of the daemon, through the autopilot's MAVLink forwarding (as
PX4 forwards between its links): STATUSTEXT and NAMED_VALUE_FLOAT from component 191, and
its own parameters over the PARAM protocol."""

import json
import os
import subprocess

from pymavlink import mavutil

from conftest import BIN, Link

M = mavutil.mavlink
DAEMON = 191


def from_daemon(msg):
    return msg.get_srcComponent() == DAEMON


def test_a_ground_station_sees_the_daemon_and_steers_it_within_safe_ranges(px4, tmp_path):
    # A SITL over UDP is a real link to the daemon, which would wait for a pilot.
    env = dict(os.environ, FALCON_LOG="warn", FALCON_FLIGHT_ENGAGE="auto", FALCON_POLICY_UPDATES="0")
    daemon = subprocess.Popen(
        [BIN, "--connect", f"udpout:127.0.0.1:{px4.port}", "--data-dir", str(tmp_path), "run", "--fill", "20", "--updates", "60", "--models", "physics", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        gcs = Link(px4.port)
        gcs.heartbeat()
        texts = []

        def statustext(condition):
            def match(msg):
                if msg.get_type() == "STATUSTEXT" and from_daemon(msg):
                    texts.append(msg.text)
                    return condition(msg.text)
                return False

            return gcs.recv(["STATUSTEXT"], timeout=120, condition=match)

        assert statustext(lambda t: "collection started" in t), texts

        gcs.mav.mav.param_request_list_send(1, DAEMON)
        names = set()
        while len(names) < 10:
            value = gcs.recv("PARAM_VALUE", timeout=20, condition=from_daemon)
            assert value is not None, f"the daemon's parameter list stopped at {sorted(names)}"
            names.add(value.param_id)
        assert {"FC_MAX_TILT", "FC_CHIRP_P", "FC_ENGAGED"} <= names

        def set_tilt(degrees):
            gcs.mav.mav.param_set_send(1, DAEMON, b"FC_MAX_TILT", degrees, M.MAV_PARAM_TYPE_REAL32)
            echo = gcs.recv("PARAM_VALUE", timeout=20, condition=lambda m: from_daemon(m) and m.param_id == "FC_MAX_TILT")
            assert echo is not None, "no PARAM_VALUE echo for FC_MAX_TILT"
            return echo.param_value

        assert abs(set_tilt(30.0) - 30.0) < 1e-4
        assert abs(set_tilt(95.0) - 30.0) < 1e-4, "an out-of-range value is refused and the echo says so"
        assert statustext(lambda t: "FC_MAX_TILT" in t and "refused" in t), texts

        seen = {}
        while not {"interrupts", "loss_phys"} <= seen.keys():
            value = gcs.recv("NAMED_VALUE_FLOAT", timeout=60, condition=from_daemon)
            assert value is not None, f"NAMED_VALUE_FLOAT so far: {seen}"
            seen[value.name] = value.value
        assert seen["loss_phys"] > 0

        # The models' RMSE comes as the daemon finishes: read while it does, so the
        # socket's buffer never fills with telemetry.
        assert statustext(lambda t: "RMSE" in t), texts
        out, err = daemon.communicate(timeout=60)
        assert daemon.returncode == 0, err
        report = json.loads(out)
        assert report["eval"][0]["model"] == "physics"
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.communicate()
