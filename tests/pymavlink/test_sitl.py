"""The built-in SITL seen through pymavlink's own message definitions, as a script would."""

import struct

from pymavlink import mavutil

from conftest import connect

M = mavutil.mavlink
PX4_OFFBOARD = 6
PX4_AUTO, PX4_AUTO_LOITER = 4, 3
COPTER_STABILIZE, COPTER_GUIDED = 0, 4
RATES_ONLY = M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE


def px4_main_mode(hb):
    return (hb.custom_mode >> 16) & 0xFF


def wait_armable(link):
    # Both autopilots refuse to arm while their estimator converges.
    for _ in range(40):
        if link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED:
            return
        link.wait_vehicle_time(0.25)
    raise AssertionError("never became armable")


def climb_to(link, metres, timeout=30):
    pos = link.recv("LOCAL_POSITION_NED", timeout=timeout, condition=lambda m: -m.z > metres - 0.3)
    assert pos is not None, f"did not reach {metres} m"
    # Let the takeoff finish: both autopilots hold their own setpoints until it has.
    link.wait_vehicle_time(1.0)


def stream_rates(link, seconds, roll_rate=0.0, thrust=0.5, mask=RATES_ONLY):
    start = link.vehicle_time_s()
    while link.vehicle_time_s() - start < seconds:
        link.mav.mav.set_attitude_target_send(0, 1, 1, mask, [1, 0, 0, 0], roll_rate, 0, 0, thrust)
        link.recv(timeout=0.02)


def stream_until(link, condition, seconds=5.0, roll_rate=0.0, thrust=0.5):
    """Keeps the rate stream going while waiting for a message (vehicle time): PX4 leaves
    Offboard when its setpoints stop for COM_OF_LOSS_T, whatever the script is waiting on."""
    start = link.vehicle_time_s()
    while link.vehicle_time_s() - start < seconds:
        link.mav.mav.set_attitude_target_send(0, 1, 1, RATES_ONLY, [1, 0, 0, 0], roll_rate, 0, 0, thrust)
        msg = link.recv(timeout=0.02, condition=condition)
        if msg is not None:
            return msg
    return None


def test_px4_flow_arm_takeoff_offboard_and_failsafe(px4):
    link, hb = connect(px4)
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.type == M.MAV_TYPE_QUADROTOR

    wait_armable(link)
    # PX4's param7 is above mean sea level: 5 m above home.
    home = link.recv("HOME_POSITION", timeout=10)
    assert home is not None, "PX4 streams HOME_POSITION"
    amsl = home.altitude / 1000.0 + 5.0
    assert link.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, amsl) == M.MAV_RESULT_ACCEPTED
    climb_to(link, 5.0)

    # OFFBOARD needs a setpoint stream first, and the stream goes on while the switch is
    # acknowledged and confirmed.
    stream_rates(link, 1.5)
    link.mav.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, PX4_OFFBOARD, 0, 0, 0, 0, 0)
    ack = stream_until(link, lambda m: m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_DO_SET_MODE)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, ack
    hb = stream_until(link, lambda m: m.get_type() == "HEARTBEAT" and px4_main_mode(m) == PX4_OFFBOARD)
    assert hb is not None, "heartbeat never showed OFFBOARD"

    # The attitude follows the commanded roll rate.
    stream_rates(link, 0.6, roll_rate=0.3)
    att = stream_until(link, lambda m: m.get_type() == "ATTITUDE", roll_rate=0.3)
    assert att is not None and att.roll > 0.08, f"roll {att and att.roll} after rolling at 0.3 rad/s"
    stream_rates(link, 0.3)

    # Stop streaming: PX4 takes over after COM_OF_LOSS_T.
    link.mav.mav.param_request_read_send(1, 1, b"COM_OF_LOSS_T", -1)
    loss_t = link.recv("PARAM_VALUE", condition=lambda m: m.param_id == "COM_OF_LOSS_T").param_value
    stopped = link.vehicle_time_s()
    texts = []

    def left_offboard(msg):
        if msg.get_type() == "STATUSTEXT":
            texts.append(msg.text)
            return False
        return px4_main_mode(msg) != PX4_OFFBOARD

    hb = link.recv(["HEARTBEAT", "STATUSTEXT"], timeout=10, condition=left_offboard)
    assert hb is not None, "no failsafe"
    took_over = link.vehicle_time_s()
    assert (px4_main_mode(hb), hb.custom_mode >> 24) == (PX4_AUTO, PX4_AUTO_LOITER), "COM_OBL_RC_ACT default is Hold"
    assert took_over - stopped <= loss_t + 0.5, f"failsafe after {took_over - stopped:.2f} s"
    assert any("offboard" in t.lower() for t in texts), texts


def test_px4_refuses_offboard_without_a_prior_stream(px4):
    link, _ = connect(px4)
    assert link.command(M.MAV_CMD_DO_SET_MODE, 1, PX4_OFFBOARD) == M.MAV_RESULT_TEMPORARILY_REJECTED


def test_every_command_gets_an_ack(px4):
    link, _ = connect(px4)
    assert link.command(M.MAV_CMD_DO_SET_SERVO, 1, 1500) == M.MAV_RESULT_UNSUPPORTED
    assert link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ODOMETRY, 50_000) == M.MAV_RESULT_ACCEPTED
    assert link.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    assert link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED


def test_px4_streams_decode_cleanly_with_crc_extra_checked(px4):
    link, _ = connect(px4)
    seen = set()
    for _ in range(400):
        msg = link.recv(timeout=1)
        assert msg is not None
        assert msg.get_type() != "BAD_DATA", f"undecodable bytes: {msg}"
        seen.add(msg.get_type())
        if {"SYS_STATUS", "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "ATTITUDE_TARGET", "HIGHRES_IMU", "EXTENDED_SYS_STATE", "ODOMETRY"} <= seen:
            break
    assert {"ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "ATTITUDE_TARGET", "HIGHRES_IMU", "EXTENDED_SYS_STATE", "ODOMETRY"} <= seen, seen
    assert link.mav.mav.total_receive_errors == 0


def test_motor_outputs_stream_on_request_as_pwm_that_lifts_the_vehicle(px4):
    link, _ = connect(px4)
    assert link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, 50_000) == M.MAV_RESULT_ACCEPTED
    wait_armable(link)
    home = link.recv("HOME_POSITION", timeout=10)
    assert home is not None, "PX4 streams HOME_POSITION"
    assert link.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, home.altitude / 1000.0 + 3.0) == M.MAV_RESULT_ACCEPTED
    climb_to(link, 3.0)
    out = link.recv("SERVO_OUTPUT_RAW", timeout=5)
    assert out is not None, "no SERVO_OUTPUT_RAW after SET_MESSAGE_INTERVAL"
    motors = [out.servo1_raw, out.servo2_raw, out.servo3_raw, out.servo4_raw]
    # Hovering: every motor well inside the 1000-2000 us range, and nothing on the rest.
    assert all(1100 < pwm < 1900 for pwm in motors), motors
    assert out.servo5_raw == 0 and out.port == 0, out


def test_px4_int_params_are_bytewise(px4):
    link, _ = connect(px4)
    link.mav.mav.param_request_read_send(1, 1, b"COM_OBL_RC_ACT", -1)
    value = link.recv("PARAM_VALUE", condition=lambda m: m.param_id == "COM_OBL_RC_ACT")
    assert value.param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", value.param_value))[0] == 5


def test_garbage_never_crashes_the_sitl(px4):
    link, _ = connect(px4)
    link.mav.write(b"\xfd\x09\x00\x00\x00\xff\xbe\x99\x99\x99" + b"\x00" * 11)  # unknown id
    link.mav.write(b"\xfe\x05junk-junk-junk")
    link.mav.write(bytes(range(256)))
    assert link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_ACCEPTED
    status = link.recv("SYS_STATUS", timeout=5, condition=lambda m: m.errors_comm > 0)
    assert status is not None, "undecodable frames were not counted in SYS_STATUS.errors_comm"
    code, _ = px4.stop()
    assert code == 0


def test_ardupilot_flow_guided_rates_and_guid_timeout(ardupilot):
    link, hb = connect(ardupilot)
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.custom_mode == COPTER_STABILIZE, "ArduCopter boots in STABILIZE"

    assert link.command(M.MAV_CMD_DO_SET_MODE, 1, COPTER_GUIDED) == M.MAV_RESULT_ACCEPTED
    wait_armable(link)
    assert link.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == M.MAV_RESULT_ACCEPTED
    climb_to(link, 5.0)

    # GUID_OPTIONS=0: thrust 0.5 is a zero climb rate, so the height holds while rolling.
    stream_rates(link, 0.6, roll_rate=0.3, thrust=0.5)
    att = link.recv("ATTITUDE")
    assert att.roll > 0.08, f"roll {att.roll}"
    stream_rates(link, 1.0, roll_rate=-0.3, thrust=0.5)
    pos = link.recv("LOCAL_POSITION_NED")
    assert abs(-pos.z - 5.0) < 0.5, f"height {-pos.z}"

    # Stop: after GUID_TIMEOUT (3 s) ArduCopter levels the vehicle.
    link.wait_vehicle_time(4.5)
    att = link.recv("ATTITUDE")
    assert abs(att.roll) < 0.05 and abs(att.pitch) < 0.05, f"not level: {att.roll} {att.pitch}"


def test_sim_records_a_tlog_that_pymavlink_replays(sitl_factory, tmp_path):
    tlog = tmp_path / "flight.tlog"
    sitl = sitl_factory("px4", "--record", str(tlog))
    link, _ = connect(sitl)
    assert link.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    link.wait_vehicle_time(1.0)
    code, _ = sitl.stop()
    assert code == 0
    replay = mavutil.mavlink_connection(str(tlog))
    types = set()
    while True:
        msg = replay.recv_match()
        if msg is None:
            break
        assert msg.get_type() != "BAD_DATA"
        types.add(msg.get_type())
    assert {"HEARTBEAT", "ATTITUDE", "COMMAND_LONG", "COMMAND_ACK", "AUTOPILOT_VERSION"} <= types, types
