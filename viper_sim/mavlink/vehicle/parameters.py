"""The parameter protocol (PARAM_REQUEST_LIST / READ / SET -> PARAM_VALUE; integers bytewise, as PX4 sends
them) and the parameters each vehicle starts with."""

from __future__ import annotations

import math

from viper_sim.errors import ConfigError
from viper_sim.mavlink import px4
from viper_sim.mavlink.link import mavutil
from viper_sim.mavlink.vehicle.geofence import fence_params
from viper_sim.mavlink.vehicle.state import VehicleState

mavlink = mavutil.mavlink

AIRFRAME_DEFAULTS = {  # take-off altitude, cruise speed, climb speed (m/s) per airframe
    "crazyflie2": {"MIS_TAKEOFF_ALT": 0.3, "MPC_XY_CRUISE": 1.0, "MPC_Z_VEL_MAX_UP": 0.5, "MPC_LAND_SPEED": 0.3},
    "x500": {"MIS_TAKEOFF_ALT": 2.5, "MPC_XY_CRUISE": 5.0, "MPC_Z_VEL_MAX_UP": 3.0, "MPC_LAND_SPEED": 0.7},
}


def starting_params(airframe: str, origins_arena, occupancy_map, frame, alt_max_m: float,
                    overrides: dict | None) -> list[dict]:
    """Each vehicle's parameters: px4.PARAMS defaults, the airframe's, the geofence around the map (in that
    vehicle's local frame, up to ``alt_max_m``) when there is a map, then ``overrides`` (px4.PARAMS names)."""
    base = {name: spec[0] for name, spec in px4.PARAMS.items()}
    base.update(AIRFRAME_DEFAULTS.get(airframe, {}))
    out = []
    for origin in origins_arena:
        p = dict(base)
        if occupancy_map is not None:
            p.update(fence_params(occupancy_map, frame, origin, alt_max_m))
        for name, value in (overrides or {}).items():
            if name not in px4.PARAMS:
                raise ConfigError(f"vehicle parameter {name!r} is unknown; known: {', '.join(px4.PARAMS)}.")
            p[name] = value
        out.append(p)
    return out


def _param_name(msg) -> str:
    name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
    return name.rstrip("\0")


class Parameters:
    """Lists, reads and sets the state's parameters; an out-of-range SET is answered with the value in force."""

    def __init__(self, state: VehicleState) -> None:
        self.state = state

    def handlers(self) -> dict:
        return {"PARAM_REQUEST_LIST": self._on_param_request_list, "PARAM_REQUEST_READ": self._on_param_request_read,
                "PARAM_SET": self._on_param_set}

    def _param_value(self, link, name: str) -> None:
        names = list(px4.PARAMS)
        _, ptype, *_ = px4.PARAMS[name]
        value = px4.encode_param(self.state.params[name], ptype)
        self.state.send(link, lambda mav: mav.param_value_send(name.encode(), value, ptype, len(names),
                                                               names.index(name)))

    def _on_param_request_list(self, link, msg) -> None:
        for name in px4.PARAMS:
            self._param_value(link, name)

    def _on_param_request_read(self, link, msg) -> None:
        names = list(px4.PARAMS)
        name = _param_name(msg)
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self._param_value(link, names[msg.param_index])
        elif name in px4.PARAMS:
            self._param_value(link, name)

    def _on_param_set(self, link, msg) -> None:
        name = _param_name(msg)
        if name not in px4.PARAMS:
            return
        _, ptype, lo, hi, _ = px4.PARAMS[name]
        if msg.param_type == px4.INT32:
            value = px4.decode_param(msg.param_value, px4.INT32)      # packed bytewise, as PX4 expects
        else:
            value = float(msg.param_value)                            # a real, or an integer cast to one
            if ptype == px4.INT32 and math.isfinite(value):
                value = int(round(value))
        if math.isfinite(value) and lo <= value <= hi:
            self.state.params[name] = value
        else:
            self.state.say(f"{name} must be in [{lo:g}, {hi:g}]", mavlink.MAV_SEVERITY_WARNING)
        self._param_value(link, name)  # the value now in force: the client sees whether it took
