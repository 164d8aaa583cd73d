"""The hand-off (ground side): send a team's next viewpoints to N vehicles and read back where they are.

Each vehicle is just an endpoint (a udp/tcp/serial connection string): simulated or real, the
hand-off does not know and does not care. It speaks as a ground station (system 255, component
190), sends a heartbeat every second, and learns each vehicle's system id from its HEARTBEAT.

``fly_to(targets)`` checks every agent's segment from where it is now (safety.check_plan) before
anything is sent, then either uploads a one-item mission and switches to MISSION (``mode=
"mission"``, arrival = MISSION_ITEM_REACHED or inside the acceptance radius) or streams
SET_POSITION_TARGET_LOCAL_NED (``mode="offboard"``: at 20 Hz and after every position report,
so a vehicle running faster than real time still sees a steady stream) and switches to OFFBOARD.
Commands are resent until acknowledged, mission uploads follow the protocol's timeouts, and
everything gives up after ``step_timeout_s`` with a LinkError naming the vehicle.

Clocks: the protocol's waits (acknowledgements, uploads, silence) are wall time. The flight's waits
(take-off, arrival, landing) count ``step_timeout_s`` / ``land_timeout_s`` on each vehicle's own
clock (``time_boot_ms`` of its LOCAL_POSITION_NED; wall time where that clock does not run): a real
vehicle's clock is the wall clock, and a simulated one slowed down by a loaded computer is given the
flight time it needs, not cut short by the computer's load. A vehicle that leaves the setpoint or
mission mode before it arrives (its own failsafe, e.g. PX4's offboard-loss HOLD, or a pilot taking
over) ends the step at once with what it said: the hand-off never takes a vehicle back.

Frames: targets and positions are map ENU; ``ArenaFrame`` turns them into each vehicle's local
NED (mission items: geodetic, from the vehicle's HOME_POSITION). The frame is given, or measured at
connection (``align``: HOME_POSITION and LOCAL_POSITION_NED, or a motion-capture origin; ``align.py``).

Autopilots: PX4 (OFFBOARD for setpoints, MISSION for missions, NAV_TAKEOFF to an AMSL altitude) or
ArduPilot (GUIDED for setpoints, AUTO for missions with item 0 as home, NAV_TAKEOFF to a height
above home in GUIDED, LAND mode), chosen from each vehicle's HEARTBEAT autopilot field.

Every failure is its own ``LinkError`` subclass with an ``end`` name the mission report uses:
``StepTimeout`` (timeout: the vehicle and its distance to the waypoint), ``VehicleCrashed``
(crash: MAV_STATE_CRITICAL / EMERGENCY, a disarm in flight, or a sudden altitude loss),
``LinkLost`` (link_lost: silence), ``CommandRefused`` (refused: with the vehicle's STATUSTEXT),
``LandFailed`` (land_failed: still armed, with the command that disarms it).
"""

from __future__ import annotations

import math
import queue
import threading
import time
from pathlib import Path

import numpy as np

from viper_sim.errors import ConfigError, LinkError
from viper_sim.mavlink import ardupilot, px4
from viper_sim.mavlink.align import AlignedTeam, Alignment, VehicleFix, align_team
from viper_sim.mavlink.arena import ArenaFrame, local_ned_to_arena, local_ned_to_map, map_to_local_ned
from viper_sim.mavlink.choices import HANDOFF_MODES
from viper_sim.mavlink.frames import GeodeticHome, ned_to_enu
from viper_sim.mavlink.link import mavutil, open_link, parse_endpoint, recv_next
from viper_sim.mavlink.safety import SafetyLimits, check_plan

mavlink = mavutil.mavlink

MODES = HANDOFF_MODES   # the one definition is mavlink/choices.py; this name stays for callers
GCS_SYSTEM, GCS_COMPONENT = 255, mavlink.MAV_COMP_ID_MISSIONPLANNER
COMMAND_RETRY_S = 0.3       # resend a command that got no COMMAND_ACK in this long (wall time)
MISSION_RETRY_S = 0.3       # resend MISSION_COUNT / the last item when the vehicle says nothing
STREAM_PERIOD_S = 0.05      # offboard setpoints at least at 20 Hz (wall time)
PROTOCOL_TYPES = {"COMMAND_ACK", "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"}
MASK_POSITION_ONLY = 0b110111111000   # SET_POSITION_TARGET_LOCAL_NED: use x, y, z; ignore the rest (yaw too)
LINK_TIMEOUT_S = 3.0        # a vehicle silent this long (wall time) has lost its link
ALTITUDE_LOSS_SHARE = 0.4   # in flight, below this share of the flight altitude: a sudden altitude loss (crash)


class StepTimeout(LinkError):
    """A vehicle did not reach its waypoint within the step timeout."""

    end = "timeout"


class ControlLost(LinkError):
    """A vehicle left the mode the hand-off flies it in before arriving: its failsafe, or a pilot took over."""

    end = "link_lost"


class VehicleCrashed(LinkError):
    """A vehicle reported a crash (MAV_STATE_CRITICAL / EMERGENCY), disarmed in flight or lost altitude."""

    end = "crash"


class LinkLost(LinkError):
    """A vehicle went silent, or never acknowledged a command."""

    end = "link_lost"


class CommandRefused(LinkError):
    """A vehicle refused a command (arm, take-off, a mode, a mission), with what it said."""

    end = "refused"


class LandFailed(LinkError):
    """A vehicle was still armed after the landing timeout; ``disarm_commands`` disarm it by hand."""

    end = "land_failed"

    def __init__(self, message: str, disarm_commands: list[str]) -> None:
        super().__init__(message)
        self.disarm_commands = disarm_commands


def disarm_command(endpoint: str, sysid: int | None) -> str:
    """The command a person runs to force-disarm one vehicle (MAVProxy, which speaks to PX4 and ArduPilot alike)."""
    target = f" --target-system {sysid}" if sysid else ""
    return f'mavproxy.py --master {endpoint}{target} --cmd "disarm force"'


class _Px4Modes:
    name, setpoints, missions, first_item = "PX4", px4.OFFBOARD, px4.MISSION, 0

    @staticmethod
    def mode_params(custom: int) -> tuple:
        main, sub = px4.split_custom_mode(custom)
        return mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub

    mode_name = staticmethod(px4.mode_name)


class _ArduPilotModes:
    name, setpoints, missions, first_item = "ArduPilot", ardupilot.GUIDED, ardupilot.AUTO, 1

    @staticmethod
    def mode_params(custom: int) -> tuple:
        return mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom, 0

    mode_name = staticmethod(ardupilot.mode_name)


class _Vehicle:
    """What the hand-off knows of one endpoint: its link, the vehicle's id and latest telemetry."""

    def __init__(self, index: int, link) -> None:
        self.index, self.link = index, link
        self.lock = threading.Lock()          # pymavlink's sender is not thread-safe
        self.sysid: int | None = None
        self.compid = 1
        self.autopilot = mavlink.MAV_AUTOPILOT_PX4
        self.modes = _Px4Modes
        self.system_status = mavlink.MAV_STATE_UNINIT
        self.last_heard = time.monotonic()    # wall time of its last message
        self.armed = False
        self.custom_mode = 0
        self.position_ned: np.ndarray | None = None
        self.velocity_ned = np.zeros(3)
        self.position_time = 0.0              # wall time of the last LOCAL_POSITION_NED
        self.position_count = 0
        self.boot_s: float | None = None      # the vehicle's own clock: time_boot_ms of its last position, s
        self.mode_held: int | None = None     # the mode the hand-off flies it in (setpoints / missions); None: none
        self.left_for: int | None = None      # the mode a HEARTBEAT showed instead, once mode_held was set
        self.words_from = 0                   # statustexts said since mode_held was set start here
        self.home: tuple[float, float, float] | None = None      # lat, lon, alt AMSL
        self.home_ned = np.zeros(3)           # where home lies in the local frame
        self.landed_state = mavlink.MAV_LANDED_STATE_UNDEFINED
        self.reached: set[int] = set()
        self.inbox: queue.Queue = queue.Queue()
        self.setpoint_ned: np.ndarray | None = None
        self.last_stream = 0.0
        self.stream_count = 0
        self.statustexts: list[str] = []

    def send(self, fn) -> None:
        with self.lock:
            try:
                fn(self.link.mav)
            except OSError:
                pass  # unreachable for now: the retry sends it again


class _FlightClock:
    """Seconds each vehicle has flown since a wait began, on its own clock (``time_boot_ms``), or wall time
    for a vehicle whose clock has not moved (an autopilot that leaves time_boot_ms at 0)."""

    def __init__(self, vehicles, jump_s: float = LINK_TIMEOUT_S) -> None:
        self.t0, self.jump_s = time.monotonic(), float(jump_s)
        self.last = {v.index: v.boot_s for v in vehicles}
        self.flown = {v.index: 0.0 for v in vehicles}

    def wall(self) -> float:
        return time.monotonic() - self.t0

    def elapsed(self, v: _Vehicle) -> float:
        b, last = v.boot_s, self.last[v.index]
        if b is not None and last is not None and b > last:
            # a clock going back (a reboot, the 49-day wrap) adds nothing, a jump ahead at most one link
            # timeout (the vehicle is silent longer than that only when its link is lost)
            self.flown[v.index] += min(b - last, self.jump_s)
        if b is not None:
            self.last[v.index] = b
        return self.flown[v.index] if self.flown[v.index] > 0 else self.wall()

    def says(self, late) -> str:
        """How the time was counted, for the sentence that says it ran out."""
        own = all(self.flown[v.index] > 0 for v in late)
        return (f" (counted on the vehicle's own clock, time_boot_ms: {self.wall():.1f} s wall)" if own
                else " (wall time: the vehicle's time_boot_ms did not advance)")


class Handoff:
    """Fly a team through its next viewpoints over MAVLink; see the module docstring."""

    def __init__(self, endpoints: list[str], *, occupancy_map, frame: ArenaFrame | None = None, limits: SafetyLimits,
                 mode: str = "offboard", altitude_m: float, acceptance_radius_m: float = 0.1,
                 step_timeout_s: float = 30.0, signing_key: bytes | None = None, tlog_dir=None,
                 settle_speed_m_s: float = 0.05, arena_scale: float | None = None,
                 land_timeout_s: float | None = None, link_timeout_s: float = LINK_TIMEOUT_S) -> None:
        """``frame``: the arena frame, or None with ``arena_scale``: measured by :meth:`align` after connect."""
        if mode not in MODES:
            raise ConfigError(f"hand-off mode must be one of {MODES}, got {mode!r}.")
        if not isinstance(endpoints, (list, tuple)) or not endpoints:
            raise ConfigError("hand-off endpoints must be a non-empty list of connection strings, one per vehicle.")
        self.endpoints = [str(parse_endpoint(e)) for e in endpoints]   # refuse a bad one before opening any
        if frame is None and arena_scale is not None:
            self.arena_scale = float(arena_scale)
        elif not isinstance(frame, ArenaFrame) or frame.n != len(endpoints):
            raise ConfigError(f"the arena frame must be an ArenaFrame with one origin per endpoint "
                              f"({len(endpoints)}), or None with arena_scale, got {frame!r}.")
        else:
            self.arena_scale = frame.arena_scale
        land_timeout_s = step_timeout_s if land_timeout_s is None else land_timeout_s
        for name, v in (("altitude_m", altitude_m), ("acceptance_radius_m", acceptance_radius_m),
                        ("step_timeout_s", step_timeout_s), ("settle_speed_m_s", settle_speed_m_s),
                        ("arena_scale", self.arena_scale), ("land_timeout_s", land_timeout_s),
                        ("link_timeout_s", link_timeout_s)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"hand-off {name} must be a positive number, got {v!r}.")
        if not limits.alt_min_m <= altitude_m <= limits.alt_max_m:
            raise ConfigError(f"hand-off altitude_m {altitude_m:g} lies outside the safety limits "
                              f"[{limits.alt_min_m:g}, {limits.alt_max_m:g}] m.")
        self.map, self.frame, self.limits, self.mode = occupancy_map, frame, limits, mode
        self.altitude_m, self.radius, self.step_timeout = float(altitude_m), float(acceptance_radius_m), float(
            step_timeout_s)
        self.signing_key, self.tlog_dir = signing_key, tlog_dir
        self.settle_speed = float(settle_speed_m_s)   # arrived = inside the radius and slower than this
        self.land_timeout, self.link_timeout = float(land_timeout_s), float(link_timeout_s)
        self.aligned: AlignedTeam | None = None
        self._airborne = False    # between a finished take-off and the landing: crash checks apply
        self.vehicles: list[_Vehicle] = []
        self.last_ack_latency_s: float | None = None   # plan -> every vehicle's acknowledgement, last fly_to
        self.packets_sent = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ---- links --------------------------------------------------------------------------------------
    def connect(self, timeout_s: float = 10.0) -> "Handoff":
        """Open every link and wait for each vehicle's heartbeat, position and home."""
        if self._thread is not None:
            return self
        try:
            for i, conn in enumerate(self.endpoints):
                tlog = None if self.tlog_dir is None else Path(self.tlog_dir) / f"handoff_vehicle{i}.tlog"
                link = open_link(conn, source_system=GCS_SYSTEM, source_component=GCS_COMPONENT, tlog_path=tlog,
                                 signing_key=self.signing_key, link_id=i + 1)
                self.vehicles.append(_Vehicle(i, link))
        except Exception:
            self.close()
            raise
        self._thread = threading.Thread(target=self._run, name="viper-handoff", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        asked_home = 0.0
        while time.monotonic() < deadline:
            missing = [v for v in self.vehicles if v.sysid is None or v.position_ned is None or v.home is None]
            if not missing:
                return self
            if time.monotonic() - asked_home > 0.5:
                asked_home = time.monotonic()
                for v in missing:
                    if v.sysid is not None and v.home is None:
                        self._command_once(v, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
            time.sleep(0.01)
        what = [f"{self.endpoints[v.index]} ({'no heartbeat' if v.sysid is None else 'no position' if v.position_ned is None else 'no home position'})"  # noqa: E501
                for v in self.vehicles if v.sysid is None or v.position_ned is None or v.home is None]
        self.close()
        raise LinkLost(f"hand-off: no answer within {timeout_s:g} s from {', '.join(what)}.")

    def _run(self) -> None:
        last_heartbeat = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now - last_heartbeat >= 1.0:
                last_heartbeat = now
                for v in self.vehicles:
                    v.send(lambda mav: mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                          mavlink.MAV_STATE_ACTIVE))
            busy = False
            for v in self.vehicles:
                for _ in range(200):
                    try:
                        with v.lock:
                            messages = recv_next(v.link)  # per datagram on UDP: garbage cannot swallow the next
                    except Exception:  # noqa: BLE001 - garbage on the line: skip it
                        continue
                    if messages is None:
                        break
                    busy = True
                    for msg in messages:
                        self._on_message(v, msg)
                if v.setpoint_ned is not None and time.monotonic() - v.last_stream >= STREAM_PERIOD_S:
                    self._stream(v)
            if not busy:
                self._stop.wait(0.002)

    def _on_message(self, v: _Vehicle, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        src = msg.get_srcSystem()
        if kind == "HEARTBEAT":
            if v.sysid is None and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID and msg.type != mavlink.MAV_TYPE_GCS:
                v.sysid, v.compid = src, msg.get_srcComponent()
                v.autopilot = msg.autopilot
                v.modes = _ArduPilotModes if msg.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA else _Px4Modes
            if src == v.sysid:
                v.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                v.custom_mode = msg.custom_mode
                if v.mode_held is not None and msg.custom_mode != v.mode_held and v.left_for is None:
                    v.left_for = msg.custom_mode   # sent after the mode's acknowledgement: the vehicle left it
                v.system_status = msg.system_status
                v.last_heard = time.monotonic()
            return
        if v.sysid is None or src != v.sysid:
            return
        v.last_heard = time.monotonic()
        if kind == "LOCAL_POSITION_NED":
            v.position_ned = np.array([msg.x, msg.y, msg.z])
            v.velocity_ned = np.array([msg.vx, msg.vy, msg.vz])
            v.position_time = time.monotonic()
            v.position_count += 1
            v.boot_s = msg.time_boot_ms / 1000.0
            if v.setpoint_ned is not None:
                self._stream(v)   # one setpoint per position report: the stream keeps pace with the vehicle
        elif kind == "HOME_POSITION":
            v.home = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
            v.home_ned = np.array([msg.x, msg.y, msg.z])
        elif kind == "EXTENDED_SYS_STATE":
            v.landed_state = msg.landed_state
        elif kind == "MISSION_ITEM_REACHED":
            v.reached.add(msg.seq)
        elif kind == "STATUSTEXT":
            v.statustexts.append(msg.text)
        elif kind in PROTOCOL_TYPES:
            target = getattr(msg, "target_system", GCS_SYSTEM)
            if target in (0, GCS_SYSTEM):
                v.inbox.put(msg)

    def _stream(self, v: _Vehicle) -> None:
        x, y, z = v.setpoint_ned
        v.last_stream = time.monotonic()
        v.stream_count += 1
        v.send(lambda mav: mav.set_position_target_local_ned_send(
            0, v.sysid, v.compid, mavlink.MAV_FRAME_LOCAL_NED, MASK_POSITION_ONLY, x, y, z, 0, 0, 0, 0, 0, 0, 0, 0))

    # ---- commands -----------------------------------------------------------------------------------
    def _command_once(self, v: _Vehicle, cmd: int, *params, confirmation: int = 0) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        v.send(lambda mav: mav.command_long_send(v.sysid, v.compid, cmd, confirmation, *p))

    def _drain(self, v: _Vehicle) -> list:
        out = []
        while True:
            try:
                out.append(v.inbox.get_nowait())
            except queue.Empty:
                return out

    def _name(self, v: _Vehicle) -> str:
        return f"vehicle {v.index} ({self.endpoints[v.index]})"

    def _check_health(self) -> None:
        """Raise LinkLost for a silent vehicle; in flight, VehicleCrashed for a reported crash, a disarm or a fall."""
        now = time.monotonic()
        for v in self.vehicles:
            if now - v.last_heard > self.link_timeout:
                raise LinkLost(f"hand-off: {self._name(v)} has been silent for {now - v.last_heard:.1f} s "
                               f"(no MAVLink message within {self.link_timeout:g} s): link lost.")
            if not self._airborne:
                continue
            if v.system_status in (mavlink.MAV_STATE_CRITICAL, mavlink.MAV_STATE_EMERGENCY):
                state = "CRITICAL" if v.system_status == mavlink.MAV_STATE_CRITICAL else "EMERGENCY"
                raise VehicleCrashed(f"hand-off: {self._name(v)} reports MAV_STATE_{state} in flight (crashed or in "
                                     f"failsafe){self._last_words(v)}.")
            if not v.armed:
                raise VehicleCrashed(f"hand-off: {self._name(v)} disarmed in flight{self._last_words(v)}.")
            if self.frame is not None and v.position_ned is not None:
                z = float(local_ned_to_arena(self.frame, v.index, v.position_ned)[2])
                if z < ALTITUDE_LOSS_SHARE * self.altitude_m:
                    raise VehicleCrashed(f"hand-off: {self._name(v)} lost altitude in flight: {z:.2f} m up, flying at "
                                         f"{self.altitude_m:g} m{self._last_words(v)}.")

    def _commands(self, cmd: int, params_of, vehicles=None, what: str = "", ask_again: bool = False) -> None:
        """Send a command to each vehicle and resend it until every one acknowledges it as accepted.
        ``ask_again``: a refusal is answered by asking again until the step timeout (a ground station
        does so for OFFBOARD, which PX4 denies while it has not yet seen the setpoint stream)."""
        vehicles = self.vehicles if vehicles is None else vehicles
        pending = {v.index: 0 for v in vehicles}
        sent_at = {v.index: -math.inf for v in vehicles}
        refused: dict[int, str] = {}
        deadline = time.monotonic() + self.step_timeout
        by_index = {v.index: v for v in vehicles}
        while pending:
            now = time.monotonic()
            self._check_health()
            if now > deadline:
                i = next((i for i in pending if i in refused), None)
                if i is not None:
                    raise CommandRefused(f"hand-off: vehicle {i} ({self.endpoints[i]}) refused {what or cmd} for "
                                         f"{self.step_timeout:g} s{refused[i]}.")
                names = ", ".join(f"vehicle {i} ({self.endpoints[i]})" for i in pending)
                raise LinkLost(f"hand-off: no COMMAND_ACK for {what or cmd} within {self.step_timeout:g} s "
                               f"from {names}.")
            for i in list(pending):
                v = by_index[i]
                for msg in self._drain(v):
                    if msg.get_type() != "COMMAND_ACK" or msg.command != cmd:
                        continue
                    if msg.result == mavlink.MAV_RESULT_ACCEPTED:
                        pending.pop(i, None)
                    elif msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
                        sent_at[i] = now
                    elif ask_again and msg.result != mavlink.MAV_RESULT_TEMPORARILY_REJECTED:
                        refused[i] = f" (MAV_RESULT {msg.result}){self._last_words(v)}"
                    elif msg.result != mavlink.MAV_RESULT_TEMPORARILY_REJECTED:
                        time.sleep(0.05)   # the STATUSTEXT that says why may trail the acknowledgement
                        raise CommandRefused(f"hand-off: vehicle {i} ({self.endpoints[i]}) refused {what or cmd} "
                                             f"(MAV_RESULT {msg.result}){self._last_words(v)}.")
                if i in pending and now - sent_at[i] >= COMMAND_RETRY_S:
                    sent_at[i] = now
                    self._command_once(v, cmd, *params_of(v), confirmation=min(pending[i], 255))
                    pending[i] += 1
            time.sleep(0.002)

    def _last_words(self, v: _Vehicle) -> str:
        return f": {v.statustexts[-1]}" if v.statustexts else ""

    def _set_mode(self, which: str, vehicles=None) -> None:
        """Switch to ``which`` ("setpoints", "missions"): OFFBOARD / MISSION on PX4, GUIDED / AUTO on ArduPilot."""
        vehicles = self.vehicles if vehicles is None else vehicles
        for modes in {v.modes for v in vehicles}:
            group = [v for v in vehicles if v.modes is modes]
            custom = getattr(modes, which)
            # PX4 denies OFFBOARD until it has seen the stream: ask again while it flows
            self._commands(mavlink.MAV_CMD_DO_SET_MODE, lambda v, c=custom, m=modes: m.mode_params(c), group,
                           f"set mode {modes.mode_name(custom)}", ask_again=custom == px4.OFFBOARD)

    def _set_mode_number(self, custom: int, vehicles) -> None:
        modes = vehicles[0].modes
        self._commands(mavlink.MAV_CMD_DO_SET_MODE, lambda v: modes.mode_params(custom), vehicles,
                       f"set mode {modes.mode_name(custom)}")

    def _wait(self, done, what: str, vehicles=None, timeout_s: float | None = None, on_timeout=None,
              flight: bool = False, watch=None) -> None:
        """Until ``done(v)`` for every vehicle. After ``timeout_s`` of wall time (``flight``: of a late vehicle's
        own clock, see the module docstring): ``on_timeout(late, how_counted)``, else LinkLost.
        ``watch(late)``: a further check each round (it raises to end the wait)."""
        vehicles = self.vehicles if vehicles is None else vehicles
        timeout_s = self.step_timeout if timeout_s is None else timeout_s
        clock = _FlightClock(vehicles, self.link_timeout)
        while True:
            late = [v for v in vehicles if not done(v)]
            if not late:
                return
            self._check_health()
            if watch is not None:
                watch(late)
            elapsed = max(clock.elapsed(v) for v in late) if flight else clock.wall()
            if elapsed > timeout_s:
                how = clock.says(late) if flight else ""
                if on_timeout is not None:
                    on_timeout(late, how)
                names = ", ".join(self._name(v) for v in late)
                raise LinkLost(f"hand-off: {names} did not {what} within {timeout_s:g} s{how}.")
            time.sleep(0.005)

    def _hold_mode(self, which: str, vehicles) -> None:
        """From now on a HEARTBEAT showing another mode than ``which`` (setpoints / missions) means the vehicle
        left it (``_check_control``)."""
        for v in vehicles:
            v.left_for, v.words_from = None, len(v.statustexts)
            v.mode_held = getattr(v.modes, which)

    def _check_control(self, vehicles, ned: np.ndarray | None) -> None:
        """ControlLost for a vehicle that left the mode the hand-off flies it in: its own failsafe (PX4 holds
        when the setpoints stop for COM_OF_LOSS_T) or a pilot took over. Waiting on would end in a timeout
        that hides why; taking it back could fight the pilot. ``ned``: this step's waypoints (None: between
        steps)."""
        for v in vehicles:
            if v.mode_held is None or v.left_for is None:
                continue
            if v.mode_held == v.modes.missions and v.modes.first_item in v.reached:
                continue   # its item reached, PX4 loiters (HOLD) as a mission ends: not a loss of control
            where = "" if ned is None else \
                f" {float(np.linalg.norm(v.position_ned - ned[v.index])):.2f} m from its waypoint"   # arena m
            said = v.statustexts[v.words_from:]
            raise ControlLost(f"hand-off: {self._name(v)} left {v.modes.mode_name(v.mode_held)} for "
                              f"{v.modes.mode_name(v.left_for)}{where}" + (f": {said[-1]}" if said else "")
                              + "; its failsafe or a pilot took over, and the hand-off never takes a vehicle "
                              "back: the mission stops here.")

    # ---- the caller's view ------------------------------------------------------------------------------
    def _need_link(self) -> None:
        if self._thread is None:
            raise LinkError("hand-off: call connect() first.")
        if self.frame is None:
            raise LinkError("hand-off: call align() after connect(): the arena frame is not known yet.")

    def fixes(self) -> list[VehicleFix]:
        """What each vehicle said about where it is (HOME_POSITION, LOCAL_POSITION_NED), for ``align``."""
        if self._thread is None:
            raise LinkError("hand-off: call connect() first.")
        return [VehicleFix(v.home, v.home_ned.copy(), v.position_ned.copy()) for v in self.vehicles]

    def align(self, alignment: Alignment, starts_map_xy=None) -> AlignedTeam:
        """Measure where the vehicles stand and fly in that frame from now on (PlanRefused, one sentence, if a
        vehicle is off its start by more than the tolerance, in a wall or off the map)."""
        names = [self._name(v) for v in self.vehicles]
        self.aligned = align_team(self.fixes(), alignment, self.arena_scale, self.map, names, starts_map_xy)
        self.frame = self.aligned.frame
        return self.aligned

    def autopilots(self) -> list[str]:
        return [v.modes.name for v in self.vehicles]

    def positions_map_enu(self) -> np.ndarray:
        """(n, 3) positions from telemetry (LOCAL_POSITION_NED), map ENU."""
        self._need_link()
        return np.array([local_ned_to_map(self.frame, v.index, v.position_ned) for v in self.vehicles])

    def takeoff(self) -> np.ndarray:
        """Arm every vehicle and climb to ``altitude_m`` above its take-off point; returns positions (map ENU)."""
        self._need_link()
        here = self.positions_map_enu()
        above = here.copy()
        above[:, 2] = self.altitude_m
        check_plan([above[i:i + 1] for i in range(len(above))], self.map, self.frame, self.limits)
        ardupilot_team = [v for v in self.vehicles if v.modes is _ArduPilotModes]
        if ardupilot_team:   # ArduCopter takes off in GUIDED only
            self._set_mode_number(ardupilot.GUIDED, ardupilot_team)
        self._commands(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, lambda v: (1,), what="arm")
        for v in self.vehicles:   # the acknowledgement says so; the next HEARTBEAT (1 Hz) may come after the climb
            v.armed = True
        # the climb is the height above the take-off point (home)
        climb = {v.index: self.altitude_m - float(local_ned_to_arena(self.frame, v.index, v.home_ned)[2])
                 for v in self.vehicles}

        def takeoff_altitude(v):   # PX4: AMSL; ArduPilot: above home
            return v.home[2] + climb[v.index] if v.modes is _Px4Modes else climb[v.index]

        self._commands(mavlink.MAV_CMD_NAV_TAKEOFF,
                       lambda v: (0, 0, 0, math.nan, math.nan, math.nan, takeoff_altitude(v)), what="takeoff")
        def height(v) -> float:
            return float(local_ned_to_arena(self.frame, v.index, v.position_ned)[2])

        def not_up(late, how: str) -> None:
            raise StepTimeout(f"hand-off: the take-off did not reach {self.altitude_m:g} m within step_timeout_s = "
                              f"{self.step_timeout:g} s{how}: " + "; ".join(
                                  f"{self._name(v)} is {height(v):.2f} m up" for v in late) + ".")

        self._wait(lambda v: abs(height(v) - self.altitude_m) <= self.radius and self._settled(v),
                   "reach the take-off altitude", flight=True, on_timeout=not_up)
        self._airborne = True
        return self.positions_map_enu()

    def dry_run(self, plan) -> list[np.ndarray]:
        """Validate a plan (a list per agent of (k, 3) map-ENU waypoints) without any link; returns it in
        each vehicle's local NED, as it would be sent. Raises PlanRefused."""
        if self.frame is None:
            raise LinkError("hand-off: a dry run needs the arena frame (given, or measured by align()).")
        waypoints = check_plan(plan, self.map, self.frame, self.limits)
        return [np.array([map_to_local_ned(self.frame, i, p) for p in w]) for i, w in enumerate(waypoints)]

    def _targets(self, targets_map_enu) -> np.ndarray:
        t = np.asarray(targets_map_enu, dtype=float)
        if t.ndim != 2 or t.shape != (len(self.vehicles), t.shape[1]) or t.shape[1] not in (2, 3):
            raise ConfigError(f"hand-off targets must be an ({len(self.vehicles)}, 2) or ({len(self.vehicles)}, 3) "
                              f"array of map-ENU points, got shape {t.shape}.")
        if t.shape[1] == 2:
            t = np.column_stack([t, np.full(len(t), self.altitude_m)])
        return t

    def fly_to(self, targets_map_enu) -> np.ndarray:
        """Fly every agent to its target (n, 2|3 map ENU; z defaults to altitude_m); returns (n, 3) positions."""
        self._need_link()
        targets = self._targets(targets_map_enu)
        starts = self.positions_map_enu()
        check_plan([targets[i:i + 1] for i in range(len(targets))], self.map, self.frame, self.limits,
                   starts_map_enu=starts)   # PlanRefused here: nothing was sent
        t0 = time.monotonic()
        ned = np.array([map_to_local_ned(self.frame, i, targets[i]) for i in range(len(targets))])
        if self.mode == "offboard":
            self._fly_offboard(ned, t0)
        else:
            self._fly_mission(ned, t0)
        return self.positions_map_enu()

    def _settled(self, v: _Vehicle) -> bool:
        return float(np.linalg.norm(v.velocity_ned)) <= self.settle_speed

    def _arrived(self, v: _Vehicle, target_ned: np.ndarray) -> bool:
        return v.position_ned is not None and float(np.linalg.norm(v.position_ned - target_ned)) <= self.radius \
            and self._settled(v)

    def _arrival_timeout(self, ned: np.ndarray):
        def raise_timeout(late, how: str) -> None:
            parts = []
            for v in late:
                gap = float(np.linalg.norm(v.position_ned - ned[v.index]))   # arena m
                t = local_ned_to_map(self.frame, v.index, ned[v.index])
                parts.append(f"{self._name(v)} is {gap:.2f} m from its waypoint (map ({t[0]:.2f}, {t[1]:.2f}) m)")
            raise StepTimeout(f"hand-off: not arrived within step_timeout_s = {self.step_timeout:g} s{how}: "
                              + "; ".join(parts) + ".")
        return raise_timeout

    def _fly_offboard(self, ned: np.ndarray, t0: float) -> None:
        self._check_control(self.vehicles, None)   # one that left OFFBOARD since the last step stays out of it
        for v in self.vehicles:
            v.stream_count = 0
            v.setpoint_ned = ned[v.index].copy()
            self._stream(v)
        not_offboard = [v for v in self.vehicles if v.custom_mode != v.modes.setpoints]
        if not_offboard:
            # PX4 switches only once setpoints stream: a few first, on the vehicle's own clock
            self._wait(lambda v: v.stream_count >= 3, "receive the setpoint stream", not_offboard)
            self._set_mode("setpoints", not_offboard)
        self._hold_mode("setpoints", [v for v in self.vehicles if v.mode_held != v.modes.setpoints])
        self.last_ack_latency_s = time.monotonic() - t0
        self._wait(lambda v: self._arrived(v, ned[v.index]), "arrive", on_timeout=self._arrival_timeout(ned),
                   flight=True, watch=lambda late: self._check_control(late, ned))

    def _fly_mission(self, ned: np.ndarray, t0: float) -> None:
        items = []
        for v in self.vehicles:
            # MISSION_ITEM_INT in the geodetic frame PX4 flies: the vehicle's home, offset to the target
            offset_enu = ned_to_enu(ned[v.index] - v.home_ned)
            lat, lon, _ = GeodeticHome(*v.home).enu_to_geodetic(offset_enu)
            rel_alt = float(-(ned[v.index][2] - v.home_ned[2]))
            item = (int(round(lat * 1e7)), int(round(lon * 1e7)), rel_alt)
            if v.modes.first_item == 1:   # ArduPilot: item 0 is home
                items.append([(int(round(v.home[0] * 1e7)), int(round(v.home[1] * 1e7)), 0.0), item])
            else:
                items.append([item])
        self._upload(items)
        for v in self.vehicles:
            v.reached.clear()
        self._set_mode("missions")
        self._hold_mode("missions", self.vehicles)
        restart = [v for v in self.vehicles if v.modes is _ArduPilotModes]
        if restart:   # ArduPilot: already in AUTO after the last step, a new mission starts with MISSION_START
            self._commands(mavlink.MAV_CMD_MISSION_START, lambda v: (1, 1), restart, "mission start")
        self.last_ack_latency_s = time.monotonic() - t0
        self._wait(lambda v: (v.modes.first_item in v.reached and self._settled(v)) or self._arrived(v, ned[v.index]),
                   "reach its waypoint", on_timeout=self._arrival_timeout(ned), flight=True,
                   watch=lambda late: self._check_control(late, ned))

    def _upload(self, missions: list[list[tuple[int, int, float]]]) -> None:
        """Upload each vehicle's items (lat e7, lon e7, relative altitude) by the mission protocol, in parallel."""
        state = {v.index: {"next": None, "last_sent": -math.inf, "done": False} for v in self.vehicles}
        deadline = time.monotonic() + self.step_timeout

        def send_count(v):
            n = len(missions[v.index])
            v.send(lambda mav: mav.mission_count_send(v.sysid, v.compid, n, mavlink.MAV_MISSION_TYPE_MISSION))

        def send_item(v, seq):
            lat, lon, alt = missions[v.index][seq]
            v.send(lambda mav: mav.mission_item_int_send(
                v.sysid, v.compid, seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT,
                int(seq == 0), 1, 0.0, self.radius, 0.0, math.nan, lat, lon, alt, mavlink.MAV_MISSION_TYPE_MISSION))

        for v in self.vehicles:
            self._drain(v)
            send_count(v)
            state[v.index]["last_sent"] = time.monotonic()
        while not all(s["done"] for s in state.values()):
            now = time.monotonic()
            self._check_health()
            if now > deadline:
                late = [i for i, s in state.items() if not s["done"]]
                raise LinkLost(f"hand-off: mission upload to vehicle(s) {late} did not finish within "
                               f"{self.step_timeout:g} s.")
            for v in self.vehicles:
                s = state[v.index]
                if s["done"]:
                    continue
                for msg in self._drain(v):
                    kind = msg.get_type()
                    if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and 0 <= msg.seq < len(missions[v.index]):
                        s["next"], s["last_sent"] = msg.seq, now
                        send_item(v, msg.seq)
                    elif kind == "MISSION_ACK" and getattr(msg, "mission_type", 0) == 0:
                        if msg.type == mavlink.MAV_MISSION_ACCEPTED and s["next"] is not None:
                            s["done"] = True
                        elif msg.type != mavlink.MAV_MISSION_ACCEPTED:
                            raise CommandRefused(f"hand-off: {self._name(v)} refused the mission (MAV_MISSION_RESULT "
                                                 f"{msg.type}){self._last_words(v)}.")
                if not s["done"] and now - s["last_sent"] >= MISSION_RETRY_S:
                    s["last_sent"] = now       # silence: say the last thing again
                    if s["next"] is None:
                        send_count(v)
                    else:
                        send_item(v, s["next"])
            time.sleep(0.002)

    def land(self) -> None:
        """Land every vehicle where it is and wait until each has disarmed (LandFailed, with the command that
        disarms each one still armed, after ``land_timeout_s``)."""
        self._need_link()
        self._airborne = False
        for v in self.vehicles:
            v.setpoint_ned = None
            v.mode_held = None   # landing changes the mode
        px4_team = [v for v in self.vehicles if v.modes is _Px4Modes]
        ardupilot_team = [v for v in self.vehicles if v.modes is _ArduPilotModes]

        def still_armed(late, how: str) -> None:
            commands = [disarm_command(self.endpoints[v.index], v.sysid) for v in late]
            names = ", ".join(self._name(v) for v in late)
            raise LandFailed(f"hand-off: {names} still armed {self.land_timeout:g} s after the landing command{how}; "
                             f"disarm by hand once it is on the ground: {'; '.join(commands)}", commands)

        try:
            if px4_team:
                self._commands(mavlink.MAV_CMD_NAV_LAND, lambda v: (0, 0, 0, math.nan, math.nan, math.nan, math.nan),
                               px4_team, what="land")
            if ardupilot_team:
                self._set_mode_number(ardupilot.LAND, ardupilot_team)
        except LinkError as exc:   # no landing command got through: whoever was armed may still be
            late = [v for v in self.vehicles if v.armed] or self.vehicles
            commands = [disarm_command(self.endpoints[v.index], v.sysid) for v in late]
            raise LandFailed(f"{str(exc).rstrip('.')}; the landing failed, disarm by hand once on the ground: "
                             f"{'; '.join(commands)}", commands) from None
        self._wait(lambda v: not v.armed, "land and disarm", timeout_s=self.land_timeout, on_timeout=still_armed,
                   flight=True)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(5.0)
        for v in self.vehicles:
            try:
                v.link.close()
            except OSError:
                pass
        self._thread = None

    def __enter__(self) -> "Handoff":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["CommandRefused", "ControlLost", "Handoff", "LandFailed", "LinkLost", "MODES", "StepTimeout",
           "VehicleCrashed", "disarm_command"]
