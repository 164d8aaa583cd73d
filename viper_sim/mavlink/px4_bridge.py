"""PX4's simulator interface (``simulator_mavlink``): the MuJoCo drones as PX4's physics and sensors.

For vehicle i the bridge listens on TCP ``port_base + i`` (4560 + i, where PX4 SITL connects)
and speaks MAVLink 2. Each step (1 / ``sensor_rate_hz`` of simulated time) it sends, at their
own rates, HIL_GPS, HIL_OPTICAL_FLOW, DISTANCE_SENSOR and HIL_STATE_QUATERNION, then HIL_SENSOR
(``time_usec`` = simulated time drives PX4's clock; content from ``hil_sensors``). It waits
for each vehicle's HIL_ACTUATOR_CONTROLS answering that HIL_SENSOR (``time_usec`` >= the
sensor's once the peer stamps its answers so, as PX4 does; else the next one to arrive), maps
it to motor thrusts (``hil_motors``) and steps the physics. The per-step messages are framed by
``Mav2Framer`` (byte-identical to pymavlink's ``pack``, several times cheaper).

Lockstep, and why neither side can stall the other:

- a vehicle that has not yet sent an actuator message (PX4 still booting, or nobody connected)
  is not waited for; while no vehicle is answering, the bridge paces itself at real time,
  so PX4 boots on sensor data at its normal rate;
- once a vehicle answers, the bridge waits up to ``late_timeout_s`` (wall clock) for each
  answer; past it, the step goes ahead on the vehicle's last motor command. An armed
  vehicle's missing answer counts as a *late step*; before arming it counts as *unanswered*;
- a peer that disconnects gets zero thrust (what ESCs do on signal loss) and is no longer
  waited for; the next connection on its port takes over, lockstepped from its first answer;
- bytes that are not MAVLink (bad CRC, garbage) are dropped and counted as *malformed*;
- sends never block: what the socket does not take waits in a bounded buffer, and a peer that
  stops reading for ``max_backlog_bytes`` is disconnected.

``lockstep=False`` is the real-time mode for a bench flight controller over serial (HITL,
``serial:/dev/ttyACM0:921600``, PX4 with ``SYS_HITL=1``): every step is paced by the wall clock
(``RealtimePacer``) and uses the latest motor command that arrived.
"""

from __future__ import annotations

import math
import select
import socket
import struct
import time
from dataclasses import dataclass, field

import numpy as np

from viper_sim.errors import ConfigError
from viper_sim.mavlink.frames import GeodeticHome
from viper_sim.mavlink.hil_motors import MotorMap, motor_map
from viper_sim.mavlink.hil_sensors import HilSensorConfig, HilSensors
from viper_sim.mavlink.link import mavutil, open_link, parse_endpoint
from viper_sim.typed_config import Checked, bounds

mavlink = mavutil.mavlink
SAFETY_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
LOCKSTEP_FLAG = mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
HIL_ACTUATOR_CONTROLS = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
BAD_DATA = mavlink.MAVLINK_MSG_ID_BAD_DATA


@dataclass(frozen=True)
class Px4BridgeConfig(Checked):
    WHAT = "px4 bridge"

    host: str = "127.0.0.1"  # where the TCP servers listen
    port_base: int = field(default=4560, metadata=bounds(1, 65000))  # vehicle i listens on port_base + i
    lockstep: bool = True  # False: real-time pacing (serial HITL)
    # wall-clock wait for an answer before the step goes ahead, s
    late_timeout_s: float = field(default=0.25, metadata=bounds(0, 60, lo_open=True))
    serial: str | None = None  # e.g. "serial:/dev/ttyACM0:921600": one vehicle, real time
    system_id: int = 1  # MAVLink system id of the simulator's messages
    component_id: int = 51  # MAV_COMP_ID_... simulators use
    max_backlog_bytes: int = 1 << 20
    max_lag_s: float = 0.1  # real-time mode: further behind than this, the backlog is dropped

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.serial is not None:
            if parse_endpoint(self.serial).kind != "serial":
                raise ConfigError(f"px4 bridge serial must be a serial connection such as "
                                  f"'serial:/dev/ttyACM0:921600', got {self.serial!r}.")
            if self.lockstep:
                raise ConfigError("px4 bridge over serial (HITL) runs in real time: "
                                  "set lockstep to false (--realtime).")


class RealtimePacer:
    """Paces steps of ``period`` s to a clock; ``clock`` and ``sleep`` are injectable for tests."""

    def __init__(self, period: float, clock=time.monotonic, sleep=time.sleep, max_lag: float = 0.1):
        self.period, self.clock, self.sleep, self.max_lag = period, clock, sleep, max_lag
        self.next_t: float | None = None
        self.overruns = 0  # times the loop fell more than max_lag behind and dropped the backlog
        self.slept_s = 0.0

    def restart(self) -> None:
        self.next_t = None

    def wait(self) -> None:
        """Return when the next step is due: sleep if early, go at once if late (catching up),
        and drop the backlog rather than race when more than ``max_lag`` behind."""
        now = self.clock()
        if self.next_t is None:
            self.next_t = now
        if now < self.next_t:
            self.sleep(self.next_t - now)
            self.slept_s += self.next_t - now
        elif now - self.next_t > self.max_lag:
            self.overruns += 1
            self.next_t = now
        self.next_t += self.period


_SENSOR = mavlink.MAVLink_hil_sensor_message
_GPS = mavlink.MAVLink_hil_gps_message
_DIST = mavlink.MAVLink_distance_sensor_message
_FLOW = mavlink.MAVLink_hil_optical_flow_message
_STATE = mavlink.MAVLink_hil_state_quaternion_message


_DECLARED_AT: dict = {}  # message class -> the declared index of the field at each payload position


def _wire_order(msg_class, fields: tuple) -> list:
    """Field values in declaration order -> the payload's order (largest types first), arrays flattened.
    pymavlink's ``orders[i]`` is the payload position of declared field i."""
    declared = _DECLARED_AT.get(msg_class)
    if declared is None:
        declared = _DECLARED_AT[msg_class] = [msg_class.orders.index(pos) for pos in range(len(msg_class.orders))]
    out = []
    for i in declared:
        v = fields[i]
        out.extend(v) if isinstance(v, (list, tuple)) else out.append(v)
    return out


def _crc_function():
    """CRC-16/MCRF4XX (MAVLink's X.25) of ``data`` from ``crc``: fastcrc's C function when pymavlink has it."""
    fast = getattr(mavlink, "mcrf4xx", None)
    if fast is not None:
        return fast

    def slow(data: bytes, crc: int) -> int:
        c = mavlink.x25crc()
        c.crc = crc
        c.accumulate(data)
        return c.crc

    return slow


_crc16 = _crc_function()
_CRC = struct.Struct("<H")


class Mav2Framer:
    """MAVLink 2 framing of the per-step messages without building pymavlink message objects.

    Byte for byte what ``msg.pack(mav)`` gives (unsigned; trailing zero bytes of the payload trimmed,
    CRC X.25 with the message's CRC extra; tests compare them), plus the sequence number, which
    ``pack`` leaves to ``MAVLink.send``. Decoding takes HIL_ACTUATOR_CONTROLS straight from a buffer
    holding exactly that one frame; anything else goes through pymavlink's parser. Per message class
    the struct, the header's constant tail and the CRC extra are looked up once (it runs at 250 Hz a drone).
    """

    def __init__(self, system_id: int, component_id: int):
        self.system_id, self.component_id = system_id, component_id
        self.seq = 0
        self._classes: dict = {}

    def _class_info(self, msg_class) -> tuple:
        msg_id = msg_class.id
        info = (msg_class.unpacker.pack,
                bytes((self.system_id, self.component_id, msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16)),
                bytes((msg_class.crc_extra,)))
        self._classes[msg_class] = info
        return info

    def pack(self, msg_class, *values) -> bytes:
        info = self._classes.get(msg_class) or self._class_info(msg_class)
        payload = info[0](*values).rstrip(b"\0") or b"\0"  # MAVLink 2 trims trailing zeros, keeps one byte
        body = bytes((len(payload), 0, 0, self.seq)) + info[1] + payload  # the header after the 0xFD magic
        self.seq = (self.seq + 1) & 0xFF
        return b"\xfd" + body + _CRC.pack(_crc16(info[2], _crc16(body, 0xFFFF)))


_ACT = mavlink.MAVLink_hil_actuator_controls_message
_ACT_SIZE = _ACT.unpacker.size
_ACT_UNPACK = _ACT.unpacker.unpack
_ACT_CRC_EXTRA = bytes((_ACT.crc_extra,))
_ACT_ID_BYTES = bytes((_ACT.id & 0xFF, (_ACT.id >> 8) & 0xFF, _ACT.id >> 16))


def decode_actuator_frame(data: bytes):
    """(time_usec, flags, controls (16,), mode) when ``data`` is exactly one valid unsigned MAVLink 2
    HIL_ACTUATOR_CONTROLS frame, else None."""
    n = len(data)
    if n < 12 or data[0] != 0xFD or data[2] != 0:
        return None
    plen = data[1]
    if n != 12 + plen or plen > _ACT_SIZE or data[7:10] != _ACT_ID_BYTES:
        return None
    if _crc16(_ACT_CRC_EXTRA, _crc16(data[1:10 + plen], 0xFFFF)) != data[10 + plen] | (data[11 + plen] << 8):
        return None
    values = _ACT_UNPACK(data[10:10 + plen] + bytes(_ACT_SIZE - plen) if plen < _ACT_SIZE else data[10:10 + plen])
    return values[0], values[1], values[2:18], values[18]


@dataclass
class VehicleStats:
    connects: int = 0
    disconnects: int = 0
    actuator_msgs: int = 0
    answered_steps: int = 0
    late_steps: int = 0  # armed, no answer within late_timeout_s
    unanswered_steps: int = 0  # not armed, no answer within late_timeout_s
    not_waited_steps: int = 0  # no answering autopilot on the port yet (booting, disconnected)
    malformed: int = 0  # bad CRC / garbage packets dropped
    backlog_drops: int = 0  # peers disconnected for not reading


class _TcpPort:
    """One vehicle's TCP server and its current client (non-blocking)."""

    def __init__(self, host: str, port: int):
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.server.bind((host, port))
        except OSError as exc:
            self.server.close()
            raise ConfigError(f"px4 bridge cannot listen on {host}:{port}: {exc.strerror or exc}.") from None
        self.server.listen(2)
        self.server.setblocking(False)
        self.conn: socket.socket | None = None
        self.address = f"tcp:{host}:{port}"

    def accept(self) -> bool:
        """Take a waiting connection (it replaces the current one); True if one was taken."""
        try:
            conn, _ = self.server.accept()
        except (BlockingIOError, InterruptedError):
            return False
        if self.conn is not None:
            self.conn.close()
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.conn = conn
        return True

    def fileno(self) -> int:
        return self.conn.fileno() if self.conn is not None else -1

    def send(self, data: bytes) -> int:
        return self.conn.send(data)

    def recv(self) -> bytes:
        return self.conn.recv(65536)

    def drop(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None

    def close(self) -> None:
        self.drop()
        self.server.close()


class _SerialPort:
    """A bench flight controller on a serial port (pymavlink's serial file through ``link.open_link``)."""

    def __init__(self, conn_str: str, system_id: int, component_id: int):
        try:
            import serial  # noqa: F401  (pymavlink's serial link needs pyserial)
        except ImportError:
            raise ConfigError(f"px4 bridge over {conn_str} needs pyserial: pip install pyserial.") from None
        self.link = open_link(conn_str, source_system=system_id, source_component=component_id)
        self.conn = self.link
        self.address = conn_str

    def accept(self) -> bool:
        return False

    def fileno(self) -> int:
        return self.link.fd if getattr(self.link, "fd", None) is not None else -1

    def send(self, data: bytes) -> int:
        self.link.write(data)
        return len(data)

    def recv(self) -> bytes:
        data = self.link.recv(4096)
        return data if data else _NO_DATA

    def drop(self) -> None:
        pass

    def close(self) -> None:
        self.link.close()


_NO_DATA = None  # a serial read with nothing waiting (not a disconnect)


class Px4Vehicle:
    """The bridge's side of one PX4 instance: its port, parser, last command and counters."""

    def __init__(self, index: int, port, motors: MotorMap, sensors: HilSensors, system_id: int, component_id: int):
        self.index, self.port, self.motors, self.sensors = index, port, motors, sensors
        self.framer = Mav2Framer(system_id, component_id)
        self.stats = VehicleStats()
        self._accept_countdown = 0
        self._new_connection()

    def _new_connection(self) -> None:
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.command = (0.0,) * 16
        self.thrusts = np.zeros(4)
        self.engaged = False  # has answered on this connection: lockstep applies
        self.armed = False
        self.peer_lockstep = False
        self.answered = False
        self.times_match = False
        self.backlog = b""

    @property
    def connected(self) -> bool:
        return self.port.conn is not None

    def fileno(self) -> int:
        return self.port.fileno()

    def poll_accept(self) -> None:
        # connected: look for a replacing connection only now and then (an accept() per step costs a syscall)
        self._accept_countdown -= 1
        if self.connected and self._accept_countdown > 0:
            return
        self._accept_countdown = 50
        if self.port.accept():
            self._new_connection()
            self.stats.connects += 1

    def disconnect(self) -> None:
        self.port.drop()
        self._new_connection()  # zero thrust, not waited for
        self.stats.disconnects += 1

    def send(self, data: bytes, max_backlog: int) -> None:
        if not self.connected:
            return
        data = self.backlog + data if self.backlog else data
        try:
            n = self.port.send(data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError:
            self.disconnect()
            return
        self.backlog = data[n:]
        if len(self.backlog) > max_backlog:
            self.stats.backlog_drops += 1
            self.disconnect()

    def read(self, sent_us: int) -> None:
        """Read what is waiting; note an actuator message at or after ``sent_us`` as the answer."""
        try:
            data = self.port.recv()
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self.disconnect()
            return
        if data is _NO_DATA:
            return
        if not data:
            self.disconnect()
            return
        fast = decode_actuator_frame(data) if self.parser.buf_len() == 0 else None
        if fast is not None:  # the usual case in lockstep: one answer in one read
            time_usec, flags, controls, mode = fast
            self._actuators(time_usec, controls, mode, flags, sent_us)
            return
        try:
            msgs = self.parser.parse_buffer(data) or ()
        except Exception:  # pymavlink raises on some corrupt frames even in robust mode
            self.stats.malformed += 1
            return
        for msg in msgs:
            msg_id = msg.get_msgId()
            if msg_id == HIL_ACTUATOR_CONTROLS:
                self._actuators(msg.time_usec, msg.controls, msg.mode, msg.flags, sent_us)
            elif msg_id == BAD_DATA:
                self.stats.malformed += 1

    def _actuators(self, time_usec: int, controls, mode: int, flags: int, sent_us: int) -> None:
        self.stats.actuator_msgs += 1
        self.command = controls
        self.armed = bool(mode & SAFETY_ARMED)
        self.peer_lockstep = bool(flags & LOCKSTEP_FLAG)
        self.thrusts = self.motors.thrusts_from_unit(controls) if self.armed else np.zeros(4)
        self.engaged = True
        # PX4 stamps its answer with the lockstep time, i.e. the HIL_SENSOR's time_usec: once a peer has been
        # seen doing so, an older stamp is a stale answer to a step that went ahead without it. A peer that
        # stamps otherwise gets any message as the answer, as Gazebo's bridge takes it.
        if time_usec >= sent_us:
            self.times_match = True
            self.answered = True
        elif not self.times_match:
            self.answered = True


class Px4Bridge:
    """PX4 simulator bridge for every drone of ``sim`` (a ``MultiDroneSim``)."""

    def __init__(self, sim, config: Px4BridgeConfig | None = None, sensor_config: HilSensorConfig | None = None,
                 home: GeodeticHome | None = None, *, clock=time.monotonic, sleep=time.sleep):
        self.sim = sim
        self.config = cfg = config or Px4BridgeConfig()
        self.sensor_config = scfg = sensor_config or HilSensorConfig()
        self.home = home or GeodeticHome()
        self.clock = clock
        self.dt = 1.0 / scfg.sensor_rate_hz
        self.physics_per_step = int(round(self.dt / sim.dt))
        if self.physics_per_step < 1 or not math.isclose(self.physics_per_step * sim.dt, self.dt, rel_tol=1e-6):
            raise ConfigError(f"sensor_rate_hz {scfg.sensor_rate_hz:g} must divide the physics rate "
                              f"{1 / sim.dt:g} Hz into whole steps.")
        if cfg.serial is not None and sim.n != 1:
            raise ConfigError(f"px4 bridge over serial flies one vehicle, the scene has {sim.n}.")
        motors = motor_map(sim.airframe, "px4")
        self.pacer = RealtimePacer(self.dt, clock, sleep, cfg.max_lag_s)
        self.vehicles: list[Px4Vehicle] = []
        try:
            for i in range(sim.n):
                port = (_SerialPort(cfg.serial, cfg.system_id, cfg.component_id) if cfg.serial is not None
                        else _TcpPort(cfg.host, cfg.port_base + i))
                sensors = HilSensors(sim, i, self.home, scfg)
                self.vehicles.append(Px4Vehicle(i, port, motors, sensors, cfg.system_id, cfg.component_id))
        except Exception:
            self.close()
            raise
        self.steps = 0
        self._thrusts = np.zeros((sim.n, 4))
        self._was_lockstepped = False

    @property
    def time_us(self) -> int:
        return int(round(self.sim.time * 1e6))

    # ------------------------------------------------------------------ one step
    def _send_sensors(self, t_us: int) -> None:
        t = t_us * 1e-6
        max_backlog = self.config.max_backlog_bytes
        for v in self.vehicles:
            s, pack = v.sensors, v.framer.pack
            s.sample_imu(self.dt)
            out = b""  # HIL_SENSOR goes last: a peer answering it has the step's other messages already
            if s.config.gps and s.gps_due(t):
                out += pack(_GPS, *_wire_order(_GPS, s.hil_gps_fields(t_us)))
            if s.range_due(t):
                s.read_range()
                out += pack(_DIST, *_wire_order(_DIST, s.distance_sensor_fields(t_us // 1000)))
            if s.flow_due(t):
                out += pack(_FLOW, *_wire_order(_FLOW, s.hil_optical_flow_fields(t_us)))
            if s.state_due(t):
                f = s.hil_state_fields(t_us)
                out += pack(_STATE, f[0], *f[1], *f[2:])
            v.answered = False
            v.send(out + pack(_SENSOR, *s.hil_sensor_fields(t_us)), max_backlog)

    def _wait_for_answers(self, t_us: int) -> None:
        waiting = [v for v in self.vehicles if v.connected and v.engaged]
        deadline = self.clock() + self.config.late_timeout_s
        while True:
            pending = [v for v in waiting if v.connected and not v.answered]
            if not pending:
                break
            remaining = deadline - self.clock()
            if remaining <= 0:
                break
            ready, _, _ = select.select(pending, [], [], remaining)
            for v in ready:
                v.read(t_us)
        if len(waiting) < len(self.vehicles):
            for v in self.vehicles:
                if v not in waiting:
                    v.stats.not_waited_steps += 1
        for v in waiting:
            if v.connected and not v.answered:
                if v.armed:
                    v.stats.late_steps += 1
                else:
                    v.stats.unanswered_steps += 1
            elif v.answered:
                v.stats.answered_steps += 1

    def _drain(self, t_us: int) -> None:
        """Read whatever has arrived, without waiting."""
        for v in self.vehicles:
            if v.connected:
                v.read(t_us)

    def step(self) -> None:
        """One sensor step: accept connections, send sensors, get motor commands, step the physics."""
        self.begin_step()
        self.end_step()

    def begin_step(self) -> None:
        """First half of a step: accept connections, pace (when not lockstepped), send the sensor messages."""
        for v in self.vehicles:
            v.poll_accept()
        t_us = self.time_us
        lockstepped = self.config.lockstep and any(v.connected and v.engaged for v in self.vehicles)
        if not lockstepped:
            if self._was_lockstepped:
                self.pacer.restart()  # coming out of lockstep: do not count the lockstep time as lag
            self.pacer.wait()
        self._was_lockstepped = lockstepped
        self._send_sensors(t_us)
        self._step_started = (t_us, lockstepped)

    def end_step(self) -> None:
        """Second half: wait for (lockstep) or take (real time) the answers, then step the physics."""
        t_us, lockstepped = self._step_started
        if lockstepped:
            self._wait_for_answers(t_us)
        else:
            self._drain(t_us)
            for v in self.vehicles:
                v.stats.not_waited_steps += 1
        for v in self.vehicles:
            self._thrusts[v.index] = v.thrusts
        self.sim.set_thrusts(self._thrusts)
        self.sim.step(self.physics_per_step)
        self.steps += 1

    def run(self, duration_s: float | None = None, *, stop=None, status_every_s: float = 0.0, on_status=None) -> None:
        """Step until ``duration_s`` of simulated time has passed, ``stop`` (an Event) is set, or Ctrl-C."""
        t_end = None if duration_s is None else self.sim.time + duration_s - 0.5 * self.dt
        next_status = self.clock() + status_every_s
        while (t_end is None or self.sim.time < t_end) and not (stop is not None and stop.is_set()):
            self.step()
            if on_status is not None and status_every_s > 0 and self.clock() >= next_status:
                next_status += status_every_s
                on_status(self.status_lines())

    # ------------------------------------------------------------------ reporting
    def status_lines(self) -> list[str]:
        truth = self.sim.truth()
        lines = []
        for v in self.vehicles:
            p = truth.position[v.index]
            s = v.stats
            state = ("armed" if v.armed else "disarmed") if v.connected else "waiting"
            lines.append(f"px4[{v.index}] {v.port.address} t={self.sim.time:7.2f}s {state:8s} "
                         f"pos ENU ({p[0]:+.2f}, {p[1]:+.2f}, {p[2]:+.2f}) m late={s.late_steps} "
                         f"unanswered={s.unanswered_steps} malformed={s.malformed} reconnects={max(s.connects - 1, 0)}")
        return lines

    def close(self) -> None:
        for v in self.vehicles:
            v.port.close()

    def __enter__(self) -> "Px4Bridge":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["Px4Bridge", "Px4BridgeConfig", "Px4Vehicle", "RealtimePacer", "VehicleStats"]
