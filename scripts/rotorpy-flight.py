#!/usr/bin/env python3
"""Fly RotorPy's AscTec Hummingbird (a 0.5 kg quad in a simulator this project did not
write) with chirps on its body-rate setpoints, and record the flight as a PX4 tlog would
hold it: HEARTBEAT (armed, Offboard), EXTENDED_SYS_STATE (in air), ATTITUDE,
ATTITUDE_QUATERNION, LOCAL_POSITION_NED and ATTITUDE_TARGET (the body rates and the
thrust, normalised to the thrust at full command).

    python3 -m venv /tmp/rotorpy && /tmp/rotorpy/bin/pip install rotorpy==3.0.0 pymavlink
    /tmp/rotorpy/bin/python scripts/rotorpy-flight.py flight.tlog --seconds 120 --seed 1
    /tmp/rotorpy/bin/python scripts/rotorpy-flight.py ood.tlog --seconds 60 --forward 6

The vehicle is flown through RotorPy's `cmd_ctbr` abstraction (collective thrust and body
rates): a proportional rate loop that the rotors' own inflow and drag damp. A position
loop holds it near seeded waypoints while one axis at a time (roll, pitch, yaw, thrust)
is swept by an 8 s chirp from 0.2 to 3 Hz; `--forward` flies hover-to-forward transitions
instead. Controller and log run at 25 Hz.

RotorPy's world is z up and its body FLU; the log is NED and FRD, through C = diag(1, -1,
-1) on both sides. `[vehicle]` for the daemon: mass_kg = 0.5, inertia_kg_m2 =
[[0.00365, 0, 0], [0, 0.00368, 0], [0, 0, 0.00703]].
"""
import argparse
import math
import struct

import numpy as np
from pymavlink.dialects.v20 import common as mav
from rotorpy.vehicles.hummingbird_params import quad_params
from rotorpy.vehicles.multirotor import Multirotor
from scipy.spatial.transform import Rotation

C = np.diag([1.0, -1.0, -1.0])
G = 9.81
# PX4's custom mode for Offboard: main mode 6 in the second byte.
OFFBOARD = 6 << 16


class Tlog:
    """A tlog: each frame behind its 8-byte big-endian time in microseconds."""

    def __init__(self, path):
        self.file = open(path, "wb")
        self.link = mav.MAVLink(self, srcSystem=1, srcComponent=1)
        self.time_us = 0

    def write(self, frame):
        self.file.write(struct.pack(">Q", self.time_us) + frame)

    def send(self, message):
        self.link.send(message)


def chirp(t, length, f0, f1, amplitude):
    """A linear chirp from f0 to f1 Hz over `length` s, zero outside it."""
    if t < 0 or t > length:
        return 0.0
    return amplitude * math.sin(2 * math.pi * (f0 * t + 0.5 * (f1 - f0) / length * t * t))


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("out", help="the tlog to write")
    p.add_argument("--seconds", type=float, default=120.0)
    p.add_argument("--seed", type=int, default=1, help="seeds the waypoints")
    p.add_argument(
        "--max-thrust-weights",
        type=float,
        default=2.5,
        help="the thrust a unit command stands for, in weights",
    )
    p.add_argument(
        "--forward",
        type=float,
        default=0.0,
        help="fly hover-to-forward transitions at this speed [m/s] instead of chirps",
    )
    a = p.parse_args()
    rng = np.random.default_rng(a.seed)
    mass = quad_params["mass"]
    hover_omega = math.sqrt(mass * G / (4 * quad_params["k_eta"]))
    state = {
        "x": np.array([0.0, 0.0, 5.0]),
        "v": np.zeros(3),
        "q": np.array([0.0, 0.0, 0.0, 1.0]),
        "w": np.zeros(3),
        "wind": np.zeros(3),
        "rotor_speeds": np.full(4, hover_omega),
    }
    quad = Multirotor(quad_params, initial_state=state, control_abstraction="cmd_ctbr", aero=True)
    max_thrust = a.max_thrust_weights * mass * G
    log = Tlog(a.out)
    dt, every = 0.01, 4
    target = np.zeros(3)
    w_cmd = np.zeros(3)
    thrust = mass * G
    for k in range(int(a.seconds / dt)):
        t = k * dt
        log.time_us = int(t * 1e6) + 1_000_000
        boot_ms = int(t * 1000) + 1000
        R = Rotation.from_quat(state["q"]).as_matrix()
        if k % every == 0:
            if k % 1000 == 0:
                target = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), 5 + rng.uniform(-1, 1)])
            # The position loop: an acceleration, its thrust vector and its attitude.
            acc = np.clip(1.5 * (target - state["x"]) - 2.0 * state["v"], -3, 3)
            if a.forward > 0:
                # Hover 5 s, speed up to `forward` over 5 s, hold it, stop; a new heading
                # every 30 s.
                phase = t % 30.0
                speed = a.forward * min(max((phase - 5) / 5, 0), 1) if phase < 20 else 0.0
                heading = 0.7 * (t // 30.0)
                v_des = speed * np.array([math.cos(heading), math.sin(heading), 0])
                acc = np.clip(2.0 * (v_des - state["v"]), -3, 3)
                acc[2] = 1.5 * (5 - state["x"][2])
            force = mass * (acc + np.array([0, 0, G]))
            z_des = force / np.linalg.norm(force)
            thrust = float(force @ R[:, 2])
            yaw_des = 0.3 * math.sin(0.2 * t)
            y_des = np.cross(z_des, [math.cos(yaw_des), math.sin(yaw_des), 0])
            y_des /= np.linalg.norm(y_des)
            R_des = np.column_stack([np.cross(y_des, z_des), y_des, z_des])
            E = 0.5 * (R_des.T @ R - R.T @ R_des)
            w_cmd = -6.0 * np.array([E[2, 1], E[0, 2], 0.5 * E[1, 0]])
            # The excitation: one 8 s chirp per channel in turn.
            if a.forward == 0:
                cycle = t % 32.0
                channel, into = int(cycle // 8.0), cycle % 8.0
                if channel < 3:
                    w_cmd[channel] += chirp(into, 8.0, 0.2, 3.0, [1.2, 1.2, 0.8][channel])
                else:
                    thrust += mass * G * chirp(into, 8.0, 0.2, 3.0, 0.3)
            w_cmd = np.clip(w_cmd, -4, 4)
            thrust = float(np.clip(thrust, 0.05 * max_thrust, max_thrust))

            R_ned = C @ R @ C
            yaw, pitch, roll = Rotation.from_matrix(R_ned).as_euler("ZYX")
            w_frd = C @ state["w"]
            q = Rotation.from_matrix(R_ned).as_quat()  # x y z w
            if k % 100 == 0:
                log.send(
                    mav.MAVLink_heartbeat_message(
                        mav.MAV_TYPE_QUADROTOR,
                        mav.MAV_AUTOPILOT_PX4,
                        mav.MAV_MODE_FLAG_SAFETY_ARMED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                        OFFBOARD,
                        mav.MAV_STATE_ACTIVE,
                        3,
                    )
                )
                log.send(mav.MAVLink_extended_sys_state_message(0, mav.MAV_LANDED_STATE_IN_AIR))
            log.send(mav.MAVLink_attitude_message(boot_ms, roll, pitch, yaw, *w_frd))
            log.send(
                mav.MAVLink_attitude_quaternion_message(
                    boot_ms, q[3], q[0], q[1], q[2], *w_frd, [0, 0, 0, 0]
                )
            )
            log.send(
                mav.MAVLink_local_position_ned_message(
                    boot_ms, *(C @ state["x"]), *(C @ state["v"])
                )
            )
            # Body rates only (the attitude ignored), as an offboard rate setpoint is.
            log.send(
                mav.MAVLink_attitude_target_message(
                    boot_ms, 0b10000000, [1, 0, 0, 0], *(C @ w_cmd), thrust / max_thrust
                )
            )
        state = quad.step(state, {"cmd_thrust": thrust, "cmd_w": w_cmd.copy()}, dt)
    log.file.close()


if __name__ == "__main__":
    main()
