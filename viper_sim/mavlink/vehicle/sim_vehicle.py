"""SimVehicle: one drone's autopilot, assembled from the vehicle's one state and its protocol parts."""

from __future__ import annotations

from dataclasses import fields

from viper_sim.mavlink import px4
from viper_sim.mavlink.link import mavutil, recv_datagram
from viper_sim.mavlink.vehicle.commands import Commands
from viper_sim.mavlink.vehicle.mission import Mission
from viper_sim.mavlink.vehicle.offboard import Offboard
from viper_sim.mavlink.vehicle.parameters import Parameters
from viper_sim.mavlink.vehicle.state import VehicleState
from viper_sim.mavlink.vehicle.telemetry import Telemetry

mavlink = mavutil.mavlink

# what SimVehicle serves from its state (v.mission, v.statustexts, v.in_air()): never to be shadowed on the vehicle
_STATE_NAMES = frozenset({f.name for f in fields(VehicleState)} | {n for n in vars(VehicleState) if n[0] != "_"})


class SimVehicle:
    """One drone's autopilot: modes, commands, mission, parameters, offboard, telemetry.

    ``state`` (a VehicleState) is all the vehicle knows; each protocol part (``commands``, ``mission_protocol``,
    ``parameters``, ``offboard``, ``telemetry``) reads and writes it, and handles its own messages. The state's
    fields and queries read as the vehicle's own (``v.mission``, ``v.statustexts``, ``v.in_air()``). A part
    asks for another part's action here (``arm``, ``set_mode``, ``start_landing``...), so that an action
    replaced on the vehicle (a test's stand-in) is the one every part uses.
    """

    def __init__(self, index: int, fleet, links: list, origin_arena, params: dict, home_arena=None) -> None:
        self.state = VehicleState(index, fleet, links, origin_arena, home_arena, dict(params))
        self.telemetry = Telemetry(self.state)
        self.commands = Commands(self.state, self)
        self.mission_protocol = Mission(self.state, self)
        self.parameters = Parameters(self.state)
        self.offboard = Offboard(self.state)
        self._handlers = {}   # message type -> handler(link, msg)
        for part in (self.commands, self.offboard, self.mission_protocol, self.parameters, self.telemetry):
            self._handlers.update(part.handlers())

    def __getattr__(self, name: str):
        state = self.__dict__.get("state")
        if state is None:
            raise AttributeError(name)
        return getattr(state, name)

    def __setattr__(self, name: str, value) -> None:
        if name in _STATE_NAMES:   # one state: a copy kept here would hide the state's own
            raise AttributeError(f"{name} belongs to the vehicle's state: set vehicle.state.{name}")
        object.__setattr__(self, name, value)

    # ---- the actions the parts ask of each other ----------------------------------------------------------
    def arm(self) -> None:
        self.commands.arm()

    def disarm(self) -> None:
        self.commands.disarm()

    def start_landing(self) -> None:
        self.commands.start_landing()

    def set_mode(self, main: int, sub: int) -> int:
        return self.commands.set_mode(main, sub)

    def set_ardupilot_mode(self, number: int) -> int:
        return self.commands.set_ardupilot_mode(number)

    def command(self, link, cmd: int, p: list, frame: int) -> int | None:
        """Run one command; the MAV_RESULT to acknowledge with (None: acknowledged already)."""
        return self.commands.command(link, cmd, p, frame)

    def send_message(self, msg_id: int, link=None) -> bool:
        """Send one message by id (telemetry, or REQUEST_MESSAGE); False when this vehicle has no such message."""
        return self.telemetry.send_message(msg_id, link)

    def has_message(self, msg_id: int) -> bool:
        return msg_id in self.telemetry.builders

    def send_telemetry(self) -> None:
        self.telemetry.send_due()

    def mode_name(self) -> str:
        return self.telemetry.mode_name()

    # ---- receiving ----------------------------------------------------------------------------------
    def poll(self, max_datagrams: int = 200) -> None:
        # datagram by datagram: a garbage datagram's unfinished frame must not swallow the next one
        s = self.state
        for link in s.links:
            for _ in range(max_datagrams):
                try:
                    messages = recv_datagram(link)
                except Exception:  # noqa: BLE001 - a malformed datagram must never stop the vehicle
                    s.refused_packets += 1
                    continue
                if messages is None:
                    break
                for msg in messages:
                    if msg.get_type() == "BAD_DATA":
                        s.refused_packets += 1
                        continue
                    s.messages_in += 1
                    s.received[msg.get_type()] += 1
                    try:
                        self.handle(link, msg)
                    except Exception:  # noqa: BLE001 - e.g. fuzzed fields; count it and go on
                        s.errors += 1

    def _for_me(self, msg) -> bool:
        target = getattr(msg, "target_system", self.state.sysid)
        comp = getattr(msg, "target_component", 1)
        return target in (0, self.state.sysid) and comp in (0, 1, mavlink.MAV_COMP_ID_AUTOPILOT1)

    def handle(self, link, msg) -> None:
        handler = self._handlers.get(msg.get_type())
        if handler is None or not self._for_me(msg):
            return
        handler(link, msg)

    # ---- the mode logic, once per tick ----------------------------------------------------------------
    def tick(self) -> None:
        s = self.state
        if s.model.crashed[s.index] and not s.crash_said:   # say it at once, as PX4 does a failure
            s.crash_said = True
            s.say(f"crash: touching {s.crash_contact()}", mavlink.MAV_SEVERITY_CRITICAL)
            self.send_message(mavlink.MAVLINK_MSG_ID_HEARTBEAT)   # MAV_STATE_CRITICAL now, not in a second
        self.mission_protocol.resend_upload_request()
        if s.in_air():
            s.flight_s += s.model.dt
            s.battery = max(0.0, 1.0 - s.flight_s / 600.0)   # ten minutes of flight
        if not s.armed:
            return
        if s.mode == px4.OFFBOARD:
            self.offboard.fly()
        elif s.mode == px4.MISSION:
            self.mission_protocol.fly()
        else:
            self.commands.fly()   # TAKEOFF, LAND, RTL, HOLD
