"""The built-in SITL seen by MAVSDK (PyPI `mavsdk` 4.x, the native MAVSDK C++ library), in
the order MAVSDK's own examples go: discover, wait for health (global position and home
included), arm, take off, offboard attitude rates, stop, land, disarm, parameters.

MAVSDK's calls block in wall time; every wait here polls a condition with a generous wall
limit, and what is checked is the vehicle's state, never how long it took."""

import time

import pytest

mavsdk = pytest.importorskip("mavsdk")

from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.info import Info, InfoError  # noqa: E402
from mavsdk.plugins.offboard import AttitudeRate, Offboard  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: E402

from conftest import SPEED  # noqa: E402

HOME = (47.397742, 8.545594, 488.0)


def wait_for(what, condition, vehicle_s):
    """Polls `condition` for about `vehicle_s` seconds of vehicle time (with room for a busy
    machine); fails naming `what`."""
    deadline = time.time() + 3.0 * vehicle_s / SPEED + 10.0
    while time.time() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


class Drone:
    def __init__(self, sitl):
        self.mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        result = self.mavsdk.add_any_connection(f"udpout://127.0.0.1:{sitl.port}")
        assert int(result) == 0, f"connection refused: {result}"
        self.system = self.mavsdk.first_autopilot(20.0)
        assert self.system is not None, "MAVSDK found no autopilot"
        self.telemetry = Telemetry(self.system)
        self.action = Action(self.system)
        self.offboard = Offboard(self.system)
        self.param = Param(self.system)
        self.info = Info(self.system)

    def version(self):
        """AUTOPILOT_VERSION as MAVSDK's Info has it, or None until it has come."""
        try:
            return self.info.get_version()
        except InfoError:
            return None

    def close(self):
        self.mavsdk.destroy()


@pytest.fixture
def drone_factory():
    drones = []
    yield lambda sitl: drones.append(Drone(sitl)) or drones[-1]
    for drone in drones:
        drone.close()


def healthy(drone):
    health = drone.telemetry.health()
    ok = health.is_global_position_ok and health.is_home_position_ok and health.is_local_position_ok
    return ok and health.is_armable


def fly_the_examples_flow(drone, takeoff_altitude_m):
    # takeoff_and_land.py / offboard_attitude.py: health first, with global position and home.
    wait_for("health (global position, home, armable)", lambda: healthy(drone), 10)
    home = drone.telemetry.home()
    assert abs(home.latitude_deg - HOME[0]) < 1e-5 and abs(home.longitude_deg - HOME[1]) < 1e-5, home
    assert abs(home.absolute_altitude_m - HOME[2]) < 1.0, home

    drone.action.set_takeoff_altitude(takeoff_altitude_m)
    drone.action.arm()
    wait_for("armed", drone.telemetry.armed, 2)
    drone.action.takeoff()
    wait_for("in air", drone.telemetry.in_air, 5)
    wait_for(
        f"{takeoff_altitude_m} m above home",
        lambda: drone.telemetry.position().relative_altitude_m > takeoff_altitude_m - 0.5,
        20,
    )
    position = drone.telemetry.position()
    assert abs(position.absolute_altitude_m - (HOME[2] + position.relative_altitude_m)) < 0.5, position

    # Offboard attitude rates: one setpoint, then start at once, as the example does.
    drone.offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.5))
    drone.offboard.start()
    wait_for("offboard active", drone.offboard.is_active, 2)
    yaw_before = drone.telemetry.heading().heading_deg
    drone.offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 30.0, 0.5))
    turned = wait_for(
        "the yaw rate flown",
        lambda: abs(((drone.telemetry.heading().heading_deg - yaw_before + 180) % 360) - 180) > 20,
        5,
    )
    assert turned
    drone.offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.5))
    drone.offboard.stop()
    assert not drone.offboard.is_active()

    drone.action.land()
    wait_for("landed", lambda: not drone.telemetry.in_air(), 30)
    wait_for("disarmed after landing", lambda: not drone.telemetry.armed(), 10)


def test_mavsdk_examples_flow_against_px4(sitl_factory, drone_factory):
    sitl = sitl_factory("px4")
    drone = drone_factory(sitl)
    assert drone.telemetry.flight_mode() in (FlightMode.HOLD, FlightMode.UNKNOWN)
    # What QGroundControl and MAVSDK read from AUTOPILOT_VERSION to pick their feature paths.
    version = wait_for("AUTOPILOT_VERSION", drone.version, 5)
    assert (version.flight_sw_major, version.flight_sw_minor) == (1, 15), version
    fly_the_examples_flow(drone, 5.0)

    assert drone.param.get_param_float("MPC_TKO_SPEED") == pytest.approx(1.5)
    assert drone.param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(5.0), "set_takeoff_altitude wrote it"
    drone.param.set_param_float("MPC_LAND_SPEED", 0.9)
    assert drone.param.get_param_float("MPC_LAND_SPEED") == pytest.approx(0.9)
    names = {p.name for p in drone.param.get_all_params().float_params}
    assert {"COM_OF_LOSS_T", "MPC_THR_HOVER"} <= names, names


def test_mavsdk_examples_flow_against_ardupilot(sitl_factory, drone_factory):
    sitl = sitl_factory("ardupilot")
    drone = drone_factory(sitl)
    wait_for("the boot mode", lambda: drone.telemetry.flight_mode() == FlightMode.STABILIZED, 5)
    fly_the_examples_flow(drone, 5.0)

    assert drone.param.get_param_float("WPNAV_SPEED_UP") == pytest.approx(250.0)
    drone.param.set_param_float("LAND_SPEED", 60.0)
    assert drone.param.get_param_float("LAND_SPEED") == pytest.approx(60.0)
