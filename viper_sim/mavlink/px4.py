"""PX4's flight modes and the parameters the simulated vehicle uses, shared by vehicle and hand-off.

PX4 packs its mode into HEARTBEAT.custom_mode as ``main_mode << 16 | sub_mode << 24``
(px4_custom_mode.h); base_mode carries MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and the armed flag.
"""

from __future__ import annotations

import struct

from viper_sim.mavlink.link import mavutil

mavlink = mavutil.mavlink

# main modes
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 5, 6, 7
# AUTO sub modes
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6


def custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


OFFBOARD = custom_mode(MAIN_OFFBOARD)              # 393216
MISSION = custom_mode(MAIN_AUTO, SUB_MISSION)      # 67371008
TAKEOFF = custom_mode(MAIN_AUTO, SUB_TAKEOFF)      # 33816576
HOLD = custom_mode(MAIN_AUTO, SUB_LOITER)          # 50593792
LAND = custom_mode(MAIN_AUTO, SUB_LAND)            # 100925440
RTL = custom_mode(MAIN_AUTO, SUB_RTL)
POSCTL = custom_mode(MAIN_POSCTL)
MODE_NAMES = {OFFBOARD: "OFFBOARD", MISSION: "MISSION", TAKEOFF: "TAKEOFF", HOLD: "HOLD", LAND: "LAND",
              RTL: "RTL", POSCTL: "POSCTL"}


def split_custom_mode(mode: int) -> tuple[int, int]:
    return (mode >> 16) & 0xFF, (mode >> 24) & 0xFF


def mode_name(mode: int) -> str:
    return MODE_NAMES.get(int(mode), f"custom mode {int(mode)}")


# The parameters a ground station can list, read and set: name -> (default, MAV_PARAM_TYPE, lo, hi, meaning).
# PX4's names where PX4 has one (MAVSDK's set_takeoff_altitude writes MIS_TAKEOFF_ALT); the geofence box is in
# the vehicle's local NED frame (metres from its take-off point), which PX4 expresses as a polygon instead.
REAL32, INT32 = mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32
PARAMS: dict[str, tuple[float, int, float, float, str]] = {
    "MIS_TAKEOFF_ALT": (1.0, REAL32, 0.05, 100.0, "take-off altitude above the take-off point, m"),
    "NAV_ACC_RAD": (0.1, REAL32, 0.01, 10.0, "mission acceptance radius, m"),
    "COM_OF_LOSS_T": (1.0, REAL32, 0.1, 60.0, "offboard loss timeout (then HOLD), s of simulation time"),
    "MPC_XY_CRUISE": (1.0, REAL32, 0.05, 20.0, "horizontal speed in missions, m/s"),
    "MPC_ACC_HOR": (1.0, REAL32, 0.1, 20.0, "acceleration along a segment, m/s^2"),
    "MPC_Z_VEL_MAX_UP": (1.0, REAL32, 0.05, 10.0, "climb speed, m/s"),
    "MPC_LAND_SPEED": (0.5, REAL32, 0.05, 5.0, "descent speed when landing, m/s"),
    "GF_ENABLE": (1, INT32, 0, 1, "1: refuse setpoints, mission items and repositions outside the fence"),
    "GF_N_MIN": (-1000.0, REAL32, -1e6, 1e6, "fence box, north min, m (local NED)"),
    "GF_N_MAX": (1000.0, REAL32, -1e6, 1e6, "fence box, north max, m"),
    "GF_E_MIN": (-1000.0, REAL32, -1e6, 1e6, "fence box, east min, m"),
    "GF_E_MAX": (1000.0, REAL32, -1e6, 1e6, "fence box, east max, m"),
    "GF_ALT_MIN": (-1.0, REAL32, -1e4, 1e4, "fence, lowest altitude above the take-off point, m"),
    "GF_ALT_MAX": (100.0, REAL32, -1e4, 1e4, "fence, highest altitude above the take-off point, m"),
}


def encode_param(value: float, param_type: int) -> float:
    """PARAM_VALUE's float field: integers bytewise (PX4 and MAVSDK's PARAM_ENCODE_BYTEWISE), reals as is."""
    if param_type == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_param(raw: float, param_type: int) -> float:
    if param_type == INT32:
        return struct.unpack("<i", struct.pack("<f", raw))[0]
    return float(raw)
