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

Frames: targets and positions are map ENU; ``ArenaFrame`` turns them into each vehicle's local
NED (mission items: geodetic, from the vehicle's HOME_POSITION).
"""

from __future__ import annotations

import math
import queue
import threading
import time
from pathlib import Path

import numpy as np

from viper_sim.errors import ConfigError, LinkError
from viper_sim.mavlink import px4
from viper_sim.mavlink.arena import ArenaFrame
from viper_sim.mavlink.frames import GeodeticHome, ned_to_enu
from viper_sim.mavlink.link import mavutil, open_link, parse_endpoint, recv_next
from viper_sim.mavlink.safety import SafetyLimits, check_plan

mavlink = mavutil.mavlink

MODES = ("offboard", "mission")
GCS_SYSTEM, GCS_COMPONENT = 255, mavlink.MAV_COMP_ID_MISSIONPLANNER
COMMAND_RETRY_S = 0.3       # resend a command that got no COMMAND_ACK in this long (wall time)
MISSION_RETRY_S = 0.3       # resend MISSION_COUNT / the last item when the vehicle says nothing
STREAM_PERIOD_S = 0.05      # offboard setpoints at least at 20 Hz (wall time)
PROTOCOL_TYPES = {"COMMAND_ACK", "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"}
MASK_POSITION_ONLY = 0b110111111000   # SET_POSITION_TARGET_LOCAL_NED: use x, y, z; ignore the rest (yaw too)


class _Vehicle:
    """What the hand-off knows of one endpoint: its link, the vehicle's id and latest telemetry."""

    def __init__(self, index: int, link) -> None:
        self.index, self.link = index, link
        self.lock = threading.Lock()          # pymavlink's sender is not thread-safe
        self.sysid: int | None = None
        self.compid = 1
        self.armed = False
        self.custom_mode = 0
        self.position_ned: np.ndarray | None = None
        self.velocity_ned = np.zeros(3)
        self.position_time = 0.0              # wall time of the last LOCAL_POSITION_NED
        self.position_count = 0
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


class Handoff:
    """Fly a team through its next viewpoints over MAVLink; see the module docstring."""

    def __init__(self, endpoints: list[str], *, occupancy_map, frame: ArenaFrame, limits: SafetyLimits,
                 mode: str = "offboard", altitude_m: float, acceptance_radius_m: float = 0.1,
                 step_timeout_s: float = 30.0, signing_key: bytes | None = None, tlog_dir=None,
                 settle_speed_m_s: float = 0.05) -> None:
        if mode not in MODES:
            raise ConfigError(f"hand-off mode must be one of {MODES}, got {mode!r}.")
        if not isinstance(endpoints, (list, tuple)) or not endpoints:
            raise ConfigError("hand-off endpoints must be a non-empty list of connection strings, one per vehicle.")
        self.endpoints = [str(parse_endpoint(e)) for e in endpoints]   # refuse a bad one before opening any
        if not isinstance(frame, ArenaFrame) or frame.n != len(endpoints):
            raise ConfigError(f"the arena frame must be an ArenaFrame with one origin per endpoint "
                              f"({len(endpoints)}), got {frame!r}.")
        for name, v in (("altitude_m", altitude_m), ("acceptance_radius_m", acceptance_radius_m),
                        ("step_timeout_s", step_timeout_s), ("settle_speed_m_s", settle_speed_m_s)):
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
        raise LinkError(f"hand-off: no answer within {timeout_s:g} s from {', '.join(what)}.")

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
            if src == v.sysid:
                v.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                v.custom_mode = msg.custom_mode
            return
        if v.sysid is None or src != v.sysid:
            return
        if kind == "LOCAL_POSITION_NED":
            v.position_ned = np.array([msg.x, msg.y, msg.z])
            v.velocity_ned = np.array([msg.vx, msg.vy, msg.vz])
            v.position_time = time.monotonic()
            v.position_count += 1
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
            if now > deadline:
                i = next((i for i in pending if i in refused), None)
                if i is not None:
                    raise LinkError(f"hand-off: vehicle {i} ({self.endpoints[i]}) refused {what or cmd} for "
                                    f"{self.step_timeout:g} s{refused[i]}.")
                names = ", ".join(f"vehicle {i} ({self.endpoints[i]})" for i in pending)
                raise LinkError(f"hand-off: no COMMAND_ACK for {what or cmd} within {self.step_timeout:g} s "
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
                        raise LinkError(f"hand-off: vehicle {i} ({self.endpoints[i]}) refused {what or cmd} "
                                        f"(MAV_RESULT {msg.result}){self._last_words(v)}.")
                if i in pending and now - sent_at[i] >= COMMAND_RETRY_S:
                    sent_at[i] = now
                    self._command_once(v, cmd, *params_of(v), confirmation=min(pending[i], 255))
                    pending[i] += 1
            time.sleep(0.002)

    def _last_words(self, v: _Vehicle) -> str:
        return f": {v.statustexts[-1]}" if v.statustexts else ""

    def _set_mode(self, custom: int, vehicles=None) -> None:
        main, sub = px4.split_custom_mode(custom)
        self._commands(mavlink.MAV_CMD_DO_SET_MODE,
                       lambda v: (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub), vehicles,
                       f"set mode {px4.mode_name(custom)}", ask_again=custom == px4.OFFBOARD)

    def _wait(self, done, what: str, vehicles=None) -> None:
        vehicles = self.vehicles if vehicles is None else vehicles
        deadline = time.monotonic() + self.step_timeout
        while True:
            late = [v for v in vehicles if not done(v)]
            if not late:
                return
            if time.monotonic() > deadline:
                names = ", ".join(f"vehicle {v.index} ({self.endpoints[v.index]})" for v in late)
                raise LinkError(f"hand-off: {names} did not {what} within {self.step_timeout:g} s.")
            time.sleep(0.005)

    # ---- the caller's view ------------------------------------------------------------------------------
    def _need_link(self) -> None:
        if self._thread is None:
            raise LinkError("hand-off: call connect() first.")

    def positions_map_enu(self) -> np.ndarray:
        """(n, 3) positions from telemetry (LOCAL_POSITION_NED), map ENU."""
        self._need_link()
        return np.array([self.frame.local_ned_to_map(v.index, v.position_ned) for v in self.vehicles])

    def takeoff(self) -> np.ndarray:
        """Arm every vehicle and climb to ``altitude_m`` above its take-off point; returns positions (map ENU)."""
        self._need_link()
        here = self.positions_map_enu()
        above = here.copy()
        above[:, 2] = self.altitude_m
        check_plan([above[i:i + 1] for i in range(len(above))], self.map, self.frame, self.limits)
        self._commands(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, lambda v: (1,), what="arm")
        # the take-off point is home (the local origin): the climb is the height above it
        climb = {v.index: self.altitude_m - float(self.frame.origins_enu[v.index, 2]) for v in self.vehicles}
        self._commands(mavlink.MAV_CMD_NAV_TAKEOFF,
                       lambda v: (0, 0, 0, math.nan, math.nan, math.nan, v.home[2] + climb[v.index]), what="takeoff")
        self._wait(lambda v: abs(-v.position_ned[2] - climb[v.index]) <= self.radius and self._settled(v),
                   "reach the take-off altitude")
        return self.positions_map_enu()

    def dry_run(self, plan) -> list[np.ndarray]:
        """Validate a plan (a list per agent of (k, 3) map-ENU waypoints) without any link; returns it in
        each vehicle's local NED, as it would be sent. Raises PlanRefused."""
        waypoints = check_plan(plan, self.map, self.frame, self.limits)
        return [np.array([self.frame.map_to_local_ned(i, p) for p in w]) for i, w in enumerate(waypoints)]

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
        ned = np.array([self.frame.map_to_local_ned(i, targets[i]) for i in range(len(targets))])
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

    def _fly_offboard(self, ned: np.ndarray, t0: float) -> None:
        for v in self.vehicles:
            v.stream_count = 0
            v.setpoint_ned = ned[v.index].copy()
            self._stream(v)
        not_offboard = [v for v in self.vehicles if v.custom_mode != px4.OFFBOARD]
        if not_offboard:
            # PX4 switches only once setpoints stream: a few first, on the vehicle's own clock
            self._wait(lambda v: v.stream_count >= 3, "receive the setpoint stream", not_offboard)
            self._set_mode(px4.OFFBOARD, not_offboard)
        self.last_ack_latency_s = time.monotonic() - t0
        self._wait(lambda v: self._arrived(v, ned[v.index]), "arrive")

    def _fly_mission(self, ned: np.ndarray, t0: float) -> None:
        items = []
        for v in self.vehicles:
            # MISSION_ITEM_INT in the geodetic frame PX4 flies: the vehicle's home, offset to the target
            offset_enu = ned_to_enu(ned[v.index] - v.home_ned)
            lat, lon, _ = GeodeticHome(*v.home).enu_to_geodetic(offset_enu)
            rel_alt = float(-(ned[v.index][2] - v.home_ned[2]))
            items.append((int(round(lat * 1e7)), int(round(lon * 1e7)), rel_alt))
        self._upload([[it] for it in items])
        for v in self.vehicles:
            v.reached.clear()
        self._set_mode(px4.MISSION)
        self.last_ack_latency_s = time.monotonic() - t0
        self._wait(lambda v: (0 in v.reached and self._settled(v)) or self._arrived(v, ned[v.index]),
                   "reach its waypoint")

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
            if now > deadline:
                late = [i for i, s in state.items() if not s["done"]]
                raise LinkError(f"hand-off: mission upload to vehicle(s) {late} did not finish within "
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
                            raise LinkError(f"hand-off: vehicle {v.index} ({self.endpoints[v.index]}) refused the "
                                            f"mission (MAV_MISSION_RESULT {msg.type}){self._last_words(v)}.")
                if not s["done"] and now - s["last_sent"] >= MISSION_RETRY_S:
                    s["last_sent"] = now       # silence: say the last thing again
                    if s["next"] is None:
                        send_count(v)
                    else:
                        send_item(v, s["next"])
            time.sleep(0.002)

    def land(self) -> None:
        """Land every vehicle where it is and wait until each has disarmed."""
        self._need_link()
        for v in self.vehicles:
            v.setpoint_ned = None
        self._commands(mavlink.MAV_CMD_NAV_LAND, lambda v: (0, 0, 0, math.nan, math.nan, math.nan, math.nan),
                       what="land")
        self._wait(lambda v: not v.armed, "land and disarm")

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


__all__ = ["Handoff", "MODES"]
