"""Simulated MAVLink vehicles, PX4 SITL style: one endpoint per drone that real ground software flies.

Vehicle i speaks as system id i+1, component 1 (MAV_COMP_ID_AUTOPILOT1), autopilot PX4, and
sends from an ephemeral UDP port to ``127.0.0.1:port_base+i`` (the client port; PX4 SITL does
the same), reading the replies there: MAVSDK listening at ``udpin://127.0.0.1:14540`` finds
vehicle 0. With ``gcs_port`` every vehicle also talks to a ground station there (QGroundControl's
14550), told apart by system id.

The whole fleet runs in one background thread: each tick (10 ms of simulation time) the
model steps, then every vehicle reads its links, runs its mode logic and sends the telemetry
that is due. Telemetry and the offboard-loss timeout run on simulation time (``time_boot_ms``
is simulation time), so a faster-than-real-time run stays coherent; the protocol's own resend
timers (mission upload) run on wall time, as packet loss does. ``speed``: ``"realtime"``,
``"max"`` (as fast as the CPU allows) or a number of times real time.

What a vehicle speaks: see the package README (messages, commands, mission and parameter
protocols, offboard, geofence, TIMESYNC, signing). The parts, one per protocol, all read and
write one ``VehicleState`` (``state.py``):

- ``commands.py``: COMMAND_LONG / COMMAND_INT, SET_MODE, arming, modes, and the flight of TAKEOFF, LAND,
  RTL, HOLD;
- ``mission.py``: the mission protocol (upload, download, clear, set current) and the flight of MISSION;
- ``parameters.py``: the PARAM_* protocol and the parameters each vehicle starts with;
- ``offboard.py``: setpoints, OFFBOARD / GUIDED, the offboard-loss failsafe; ``geofence.py``: the fence;
- ``telemetry.py``: the messages sent at their intervals or on request, TIMESYNC;
- ``sim_vehicle.py``: ``SimVehicle``, which assembles them (receiving, dispatch, the tick);
- ``fleet.py``: ``VehicleFleet`` (the thread, the links) and ``start_fleet``.
"""

from viper_sim.mavlink.vehicle.commands import FORCE_MAGIC
from viper_sim.mavlink.vehicle.fleet import AUTOPILOTS, MODELS, VehicleFleet, start_fleet
from viper_sim.mavlink.vehicle.geofence import fence_params
from viper_sim.mavlink.vehicle.mission import MISSION_RETRIES, MISSION_TIMEOUT_S, NAV_COMMANDS, MissionItem
from viper_sim.mavlink.vehicle.offboard import OFFBOARD_MIN_GAP_S
from viper_sim.mavlink.vehicle.parameters import AIRFRAME_DEFAULTS
from viper_sim.mavlink.vehicle.sim_vehicle import SimVehicle
from viper_sim.mavlink.vehicle.state import DEFAULT_INTERVALS, VehicleState
from viper_sim.mavlink.vehicle.telemetry import CAPABILITIES, PX4_VERSION, SENSORS

__all__ = ["AIRFRAME_DEFAULTS", "AUTOPILOTS", "CAPABILITIES", "DEFAULT_INTERVALS", "FORCE_MAGIC", "MISSION_RETRIES",
           "MISSION_TIMEOUT_S", "MODELS", "NAV_COMMANDS", "OFFBOARD_MIN_GAP_S", "PX4_VERSION", "SENSORS", "MissionItem",
           "SimVehicle", "VehicleFleet", "VehicleState", "fence_params", "start_fleet"]
