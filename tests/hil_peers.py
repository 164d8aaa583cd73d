"""Scripted autopilot peers for the HIL bridge tests and benchmark (stand-ins for PX4 and ArduPilot SITL).

``Px4Peer`` connects to the bridge's TCP port like PX4's ``simulator_mavlink``, reads HIL_SENSOR
(gyro) and HIL_STATE_QUATERNION (position from lat/lon/alt, velocity, attitude), and answers
every HIL_SENSOR with HIL_ACTUATOR_CONTROLS (time_usec = the sensor's, lockstep flag, armed
mode). ``ArduPilotPeer`` sends 40-byte servo packets over UDP like ArduPilot's SITL and flies
on the JSON replies. Both run ``QuadController``, a small position / attitude / rate controller
written in NED / FRD from the wire values alone (its own projection, rotations and mixer), so a
frame or sign error in the bridge shows up as a drone that does not hover.

Fault injection for the protocol tests: answer late, disconnect and reconnect, send garbage,
repeat or rewind frame counts.
"""

from __future__ import annotations

import json
import math
import os
import socket
import struct
import threading
import time

import numpy as np

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from viper_sim.mavlink.hil_motors import QUAD_X_OUTPUTS, motor_map  # noqa: E402
from viper_sim.sim.airframe import load_airframe  # noqa: E402

EARTH_R = 6371000.0
G = 9.81


class QuadController:
    """Position PD (+ z integral) -> thrust vector -> attitude P -> rate P, quad X mixer; all NED / FRD."""

    def __init__(self, airframe: str, autopilot: str, kp=4.0, kd=3.2, ki_z=1.0, k_att=9.0, k_rate=22.0,
                 max_tilt_deg=30.0):
        af = load_airframe(airframe)
        self.map = motor_map(af, autopilot)
        self.mass, self.inertia = af.mass, np.asarray(af.inertia, dtype=float)
        self.kp, self.kd, self.ki_z, self.k_att, self.k_rate = kp, kd, ki_z, k_att, k_rate
        self.max_tan = math.tan(math.radians(max_tilt_deg))
        a, b = np.abs(af.rotor_xy[0])
        k = float(abs(af.yaw_coeff[0]))
        spin = -1.0 if self.map.spin_reversed else 1.0
        cols = []
        for sx, sy, ccw in QUAD_X_OUTPUTS:
            x_frd, y_frd = sx * a, -sy * b
            # thrust along -z FRD: roll torque -y f, pitch torque +x f; a CCW prop yaws the body +z FRD
            cols.append([1.0, -y_frd, x_frd, spin * (k if ccw else -k)])
        self.mix = np.linalg.inv(np.array(cols).T)
        self._mix = [tuple(row) for row in self.mix.tolist()]
        self.z_int = 0.0

    def thrusts(self, p, v, q, gyro, p_ref, yaw_ref: float, dt: float) -> list[float]:
        """Per-output thrusts (N, autopilot output order) for state (NED, FRD -> NED quaternion, FRD rates).

        Written out in scalars: a few dozen floats a step, where numpy's per-call overhead cost more than
        the arithmetic (the peer answers every HIL_SENSOR, as PX4's controller runs on its own core)."""
        px, py, pz = (float(c) for c in p)
        rx, ry, rz = (float(c) for c in p_ref)
        vx, vy, vz = (float(c) for c in v)
        ex, ey, ez = px - rx, py - ry, pz - rz
        if abs(ez) < 0.1:  # no wind-up during take-off
            self.z_int = min(1.0, max(-1.0, self.z_int + ez * dt))
        kp, kd = self.kp, self.kd
        ax, ay = -kp * ex - kd * vx, -kp * ey - kd * vy
        az = -kp * ez - kd * vz - self.ki_z * self.z_int
        h = math.hypot(ax, ay)
        if h > self.max_tan * G:
            ax, ay = ax * (self.max_tan * G / h), ay * (self.max_tan * G / h)
        m = self.mass
        fx, fy, fz = m * ax, m * ay, m * (az - G)
        # body axes in NED: the columns of the attitude's rotation matrix
        qw, qx, qy, qz = (float(c) for c in q)
        bx = (1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy + qw * qz), 2 * (qx * qz - qw * qy))
        by = (2 * (qx * qy - qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz + qw * qx))
        bz = (2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy))
        f_norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        dz = (-fx / f_norm, -fy / f_norm, -fz / f_norm)  # desired body z
        dy = _cross(dz, (math.cos(yaw_ref), math.sin(yaw_ref), 0.0))
        n = math.sqrt(dy[0] * dy[0] + dy[1] * dy[1] + dy[2] * dy[2])
        dy = (dy[0] / n, dy[1] / n, dy[2] / n)
        dx = _cross(dy, dz)
        # attitude error: vee(R_des^T R - R^T R_des) / 2
        e_r = (0.5 * (_dot(dz, by) - _dot(bz, dy)), 0.5 * (_dot(dx, bz) - _dot(bx, dz)),
               0.5 * (_dot(dy, bx) - _dot(by, dx)))
        wx, wy, wz = (float(c) for c in gyro)
        jx, jy, jz = (float(c) for c in self.inertia)
        k_att, k_rate = self.k_att, self.k_rate
        jw = (jx * wx, jy * wy, jz * wz)
        tx = jx * (k_rate * (-k_att * e_r[0] - wx)) + (wy * jw[2] - wz * jw[1])
        ty = jy * (k_rate * (-k_att * e_r[1] - wy)) + (wz * jw[0] - wx * jw[2])
        tz = jz * (k_rate * (-k_att * e_r[2] - wz)) + (wx * jw[1] - wy * jw[0])
        thrust = -(fx * bz[0] + fy * bz[1] + fz * bz[2])
        f_max = self.map.max_thrust
        return [min(f_max, max(0.0, row[0] * thrust + row[1] * tx + row[2] * ty + row[3] * tz)) for row in self._mix]

    def units(self, f) -> list[float]:
        """Per-output thrusts -> motor outputs in 0..1 (``MotorMap.unit_from_thrust`` for a short list)."""
        e, f_max = self.map.expo, self.map.max_thrust
        out = []
        for fj in f:
            x = min(1.0, max(0.0, fj / f_max))
            out.append(x if e <= 1e-9 else (-(1.0 - e) + math.sqrt((1.0 - e) ** 2 + 4.0 * e * x)) / (2.0 * e))
        return out


def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def yaw_of_ned(q) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


_STATE_ID = mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
_SENSOR_ID = mavlink2.MAVLINK_MSG_ID_HIL_SENSOR
_ACT = mavlink2.MAVLink_hil_actuator_controls_message


def _flat_positions(cls) -> dict[str, slice]:
    """Field name -> its slice of the payload unpacked by ``cls.unpacker`` (arrays flattened, largest types first)."""
    out, k = {}, 0
    for pos in range(len(cls.orders)):
        decl = cls.orders.index(pos)
        length = cls.array_lengths[decl] or 1
        out[cls.fieldnames[decl]] = slice(k, k + length)
        k += length
    return out


class _FastDecoder:
    """The payload of one message type -> the named fields, with one struct call (a C++ autopilot's parser
    costs microseconds; pymavlink's message objects cost ~100 us)."""

    def __init__(self, cls, *names: str):
        self.unpack, self.size = cls.unpacker.unpack, cls.unpacker.size
        pos = _flat_positions(cls)
        self.slices = [pos[name] for name in names]

    def __call__(self, payload: bytes) -> list:
        if len(payload) < self.size:  # MAVLink 2 trims trailing zero bytes
            payload += bytes(self.size - len(payload))
        v = self.unpack(payload)
        return [v[sl] if sl.stop - sl.start > 1 else v[sl.start] for sl in self.slices]


_FAST = {_STATE_ID: _FastDecoder(mavlink2.MAVLink_hil_state_quaternion_message,
                                 "lat", "lon", "alt", "vx", "vy", "vz", "attitude_quaternion"),
         _SENSOR_ID: _FastDecoder(mavlink2.MAVLink_hil_sensor_message, "time_usec", "xgyro", "ygyro", "zgyro")}


def _mcrf4xx(data: bytes, crc: int) -> int:
    c = mavlink2.x25crc()
    c.crc = crc
    c.accumulate(data)
    return c.crc


class _ActuatorFramer:
    """HIL_ACTUATOR_CONTROLS as MAVLink 2 bytes, the way PX4's C library frames it (struct + X.25 CRC)."""

    def __init__(self, system_id: int = 1, component_id: int = 1):
        self.ids = bytes((system_id, component_id, _ACT.id & 0xFF, (_ACT.id >> 8) & 0xFF, _ACT.id >> 16))
        self.seq = 0

    def __call__(self, time_usec: int, controls, mode: int, flags: int) -> bytes:
        payload = _ACT.unpacker.pack(time_usec, flags, *controls, mode).rstrip(b"\0") or b"\0"
        body = bytes((len(payload), 0, 0, self.seq)) + self.ids + payload
        self.seq = (self.seq + 1) & 0xFF
        crc = _mcrf4xx(bytes((_ACT.crc_extra,)), _mcrf4xx(body, 0xFFFF))
        return b"\xfd" + body + struct.pack("<H", crc)


class _PeerBase:
    def __init__(self, target):
        self.target = target if callable(target) else (lambda t, _p=np.asarray(target, float): _p)
        self.log_t: list[float] = []
        self.log_p: list[np.ndarray] = []
        self.stop_event = threading.Event()
        self.thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def start(self) -> "_PeerBase":
        self.thread = threading.Thread(target=self._run_safe, daemon=True)
        self.thread.start()
        return self

    def _run_safe(self) -> None:
        try:
            self.run()
        except BaseException as exc:  # surfaced by stop() in the test
            self.error = exc

    def stop(self, timeout: float = 5.0) -> None:
        self.stop_event.set()
        if self.thread is not None:
            self.thread.join(timeout)
            assert not self.thread.is_alive(), "peer thread did not stop"
        if self.error is not None:
            raise self.error


class Px4Peer(_PeerBase):
    """A PX4-like autopilot on the bridge's TCP port (see module docstring).

    home: (lat deg, lon deg, alt m) the bridge's geodetic home, as PX4 would get it from its
    first GPS fix; positions are projected around it (equirectangular, spherical earth).
    target: NED (3,) or a callable t -> NED. arm_at_s: simulated time of arming.
    late: {sensor index: seconds to sleep before answering}. disconnect_at: sensor index at which
    to close the socket, reconnecting after ``reconnect_after_s``. garbage_at: indexes at which to
    send a corrupted actuator packet and random bytes before the real answer.
    """

    def __init__(self, port: int, home, target, *, airframe="x500", arm_at_s=0.1, late=None, disconnect_at=None,
                 reconnect_after_s=0.05, garbage_at=(), connect_timeout_s=5.0, host="127.0.0.1", fast=False):
        super().__init__(target)
        self.fast = fast
        self._pending = b""
        self.port, self.host, self.home = port, host, home
        self.ctrl = QuadController(airframe, "px4")
        self.arm_at_s = arm_at_s
        self.late = dict(late or {})
        self.disconnect_at = disconnect_at
        self.reconnect_after_s = reconnect_after_s
        self.garbage_at = set(garbage_at)
        self.connect_timeout_s = connect_timeout_s
        self.sensor_count = 0
        self.answers = 0
        self.reconnected = False
        self.messages: dict[str, list] = {}  # the first few of each type, for the protocol tests
        self.keep = 5

    def _connect(self) -> socket.socket:
        deadline = time.monotonic() + self.connect_timeout_s
        while True:
            try:
                s = socket.create_connection((self.host, self.port), timeout=1.0)
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                s.settimeout(0.5)
                return s
            except OSError:
                if time.monotonic() > deadline or self.stop_event.is_set():
                    raise
                time.sleep(0.02)

    def _project(self, lat_e7: int, lon_e7: int, alt_mm: int) -> tuple[float, float, float]:
        lat0, lon0, alt0 = self.home
        n = math.radians(lat_e7 * 1e-7 - lat0) * EARTH_R
        e = math.radians(lon_e7 * 1e-7 - lon0) * EARTH_R * math.cos(math.radians(lat0))
        return n, e, -(alt_mm * 1e-3 - alt0)

    def open(self) -> "Px4Peer":
        """Connect (the bridge must be listening); ``serve_once`` or ``run`` then answer its messages."""
        self.sock = self._connect()
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.framer = _ActuatorFramer(1, 1)
        self._new_parser()
        self.p = self.v = None
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.yaw_ref = None
        self.last_t = None
        return self

    def _new_parser(self) -> None:
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True

    def run(self) -> None:
        self.open()
        try:
            while not self.stop_event.is_set() and self.serve_once():
                pass
        finally:
            self.sock.close()

    def serve_until_answered(self, timeout_s: float = 5.0) -> None:
        """Single-threaded use: read until one more HIL_SENSOR has been answered."""
        target = self.answers + 1
        deadline = time.monotonic() + timeout_s
        while self.answers < target:
            if time.monotonic() > deadline or not self.serve_once():
                raise TimeoutError("the bridge sent no HIL_SENSOR to answer")

    def serve_once(self) -> bool:
        """Read what arrived and answer each HIL_SENSOR; False once the bridge closed the connection."""
        try:
            data = self.sock.recv(65536)
        except socket.timeout:
            return True
        except OSError:
            return False
        if not data:
            return False
        if self.fast:
            return self._serve_fast(data)
        for msg in self.parser.parse_buffer(data) or ():
            kind = msg.get_type()
            if len(self.messages.setdefault(kind, [])) < self.keep:
                self.messages[kind].append(msg)
            if kind == "HIL_STATE_QUATERNION":
                self._state(msg.lat, msg.lon, msg.alt, msg.vx, msg.vy, msg.vz, msg.attitude_quaternion)
            elif kind == "HIL_SENSOR":
                if not self._answer(msg.time_usec, (msg.xgyro, msg.ygyro, msg.zgyro)):
                    return True  # reconnected: the rest of this buffer belonged to the old connection
        return True

    def _serve_fast(self, data: bytes) -> bool:
        """Benchmark path: split the MAVLink 2 frames and decode only the fields the controller uses of
        HIL_STATE_QUATERNION and HIL_SENSOR (``_FastDecoder``); answers framed by ``_ActuatorFramer``.
        No CRC check: the bridge's framing is checked byte for byte against pymavlink in the tests."""
        buf = self._pending + data
        i, n = 0, len(buf)
        while n - i >= 12:
            if buf[i] != 0xFD:
                i += 1
                continue
            plen = buf[i + 1]
            end = i + 12 + plen
            if end > n:
                break
            msg_id = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
            decode = _FAST.get(msg_id)
            if decode is not None:
                values = decode(buf[i + 10:i + 10 + plen])
                if msg_id == _STATE_ID:
                    self._state(*values)
                elif not self._answer(values[0], values[1:]):
                    self._pending = b""
                    return True
            i = end
        self._pending = buf[i:]
        return True

    def _state(self, lat: int, lon: int, alt: int, vx: int, vy: int, vz: int, quaternion) -> None:
        self.p = self._project(lat, lon, alt)
        self.v = (vx * 0.01, vy * 0.01, vz * 0.01)
        self.q = tuple(float(c) for c in quaternion)
        if self.yaw_ref is None:
            self.yaw_ref = yaw_of_ned(self.q)

    def _answer(self, time_usec: int, gyro) -> bool:
        """Answer the HIL_SENSOR stamped ``time_usec`` (gyro FRD rad/s) with HIL_ACTUATOR_CONTROLS."""
        k = self.sensor_count
        self.sensor_count += 1
        t = time_usec * 1e-6
        dt = 0.004 if self.last_t is None else max(t - self.last_t, 1e-4)
        self.last_t = t
        armed = t >= self.arm_at_s and self.p is not None
        controls = [0.0] * 16
        if armed:
            f = self.ctrl.thrusts(self.p, self.v, self.q, gyro, self.target(t), self.yaw_ref, dt)
            controls[:4] = self.ctrl.units(f)
            self.log_t.append(t)
            self.log_p.append(np.array(self.p))
        mode = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        if self.fast:
            packet = self.framer(time_usec, controls, mode, 1)
        else:
            packet = self.mav.hil_actuator_controls_encode(time_usec, controls, mode, 1).pack(self.mav)
        if k in self.late:
            time.sleep(self.late[k])
        if k in self.garbage_at:
            bad = bytearray(packet)
            bad[-3] ^= 0x5A  # payload byte: the CRC no longer matches
            self.sock.sendall(bytes(bad) + b"garbage-not-mavlink")
        if k == self.disconnect_at:
            self.sock.close()
            time.sleep(self.reconnect_after_s)
            self.sock = self._connect()
            self._new_parser()
            self.reconnected = True
            return False
        self.sock.sendall(packet)
        self.answers += 1
        return True


class ArduPilotPeer(_PeerBase):
    """An ArduPilot-like SITL: 40-byte servo packets (magic 18458) over UDP, flying on the JSON replies.

    frames: how many servo packets to send (then it stops). rate_hz: the packet's frame_rate.
    repeat_at / rewind_at / skip_at: frame indexes where the count is sent again, goes back to 0,
    or jumps by 5. garbage_at: indexes before which a malformed packet is sent.
    reply_timeout_s: re-send the same frame when no reply came within it (ArduPilot does after 10 s).
    """

    def __init__(self, port: int, target, *, frames: int, airframe="x500", rate_hz=1200, arm_at_s=0.1,
                 repeat_at=(), rewind_at=(), skip_at=(), garbage_at=(), reply_timeout_s=1.0, host="127.0.0.1"):
        super().__init__(target)
        self.addr = (host, port)
        self.frames, self.rate_hz, self.arm_at_s = frames, rate_hz, arm_at_s
        self.ctrl = QuadController(airframe, "ardupilot")
        self.repeat_at, self.rewind_at, self.skip_at = set(repeat_at), set(rewind_at), set(skip_at)
        self.garbage_at = set(garbage_at)
        self.reply_timeout_s = reply_timeout_s
        self.replies: list[dict] = []
        self.reply_lines: list[bytes] = []
        self.resends = 0
        self.sent = 0

    def open(self) -> "ArduPilotPeer":
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(self.reply_timeout_s)
        self.pwm = [1000] * 16
        self.count = 0
        self.k = 0
        self.yaw_ref = None
        self.state = None
        self.packet = None
        return self

    def close(self) -> None:
        self.sock.close()

    def run(self) -> None:
        self.open()
        try:
            while self.k < self.frames and not self.stop_event.is_set():
                for _ in range(self.send_frame()):
                    if not self.take_reply():
                        return
        finally:
            self.close()

    def send_frame(self) -> int:
        """Compute the PWM from the last reply and send frame k; returns how many replies to expect."""
        k = self.k
        if k in self.rewind_at:
            self.count = 0
        elif k in self.skip_at:
            self.count += 5
        pwm = self.pwm
        if k in self.garbage_at:
            self.sock.sendto(struct.pack("<HHI16H", 12345, self.rate_hz, self.count, *pwm), self.addr)
            self.sock.sendto(b"\x1a\x48" + b"short", self.addr)
            self.sock.sendto(struct.pack("<HHI16H", 18458, 0, self.count, *pwm), self.addr)  # zero frame rate
        if self.state is not None and self.state["timestamp"] >= self.arm_at_s:
            st = self.state
            p, v, q = np.array(st["position"]), np.array(st["velocity"]), np.array(st["quaternion"])
            if self.yaw_ref is None:
                self.yaw_ref = yaw_of_ned(q)
            f = self.ctrl.thrusts(p, v, q, st["imu"]["gyro"], self.target(st["timestamp"]), self.yaw_ref,
                                  1.0 / self.rate_hz)
            pwm[:4] = [int(round(1000 + 1000 * x)) for x in self.ctrl.units(f)]
            self.log_t.append(st["timestamp"])
            self.log_p.append(p)
        self.packet = struct.pack("<HHI16H", 18458, self.rate_hz, self.count, *pwm)
        sends = 2 if k in self.repeat_at else 1
        for _ in range(sends):
            self.sock.sendto(self.packet, self.addr)
            self.sent += 1
        self.count += 1
        self.k += 1
        return sends

    def take_reply(self, max_resends: int = 3) -> bool:
        """Wait for one JSON reply, re-sending the frame on timeout as ArduPilot does; False when stopped
        or after ``max_resends`` unanswered re-sends."""
        while True:
            try:
                data, _ = self.sock.recvfrom(4096)
                break
            except socket.timeout:
                if self.stop_event.is_set() or self.resends >= max_resends:
                    return False
                self.resends += 1
                self.sock.sendto(self.packet, self.addr)
        self.reply_lines.append(data)
        reply = json.loads(data.decode("ascii"))
        self.replies.append(reply)
        self.state = reply
        return True


def place_drone(sim, pos, quat=(1, 0, 0, 0), vel=(0, 0, 0), rates=(0, 0, 0)) -> None:
    """Put drone 0 of a MultiDroneSim at a pose and velocity by hand (qpos, qvel), then mj_forward."""
    import mujoco

    sim.data.qpos[0:7] = [*pos, *quat]
    sim.data.qvel[0:6] = [*vel, *rates]
    mujoco.mj_forward(sim.model, sim.data)


def quiet_sensors(**kw):
    """A HilSensorConfig with every noise off (sensor fields exact), plus ``kw``."""
    from viper_sim.mavlink.hil_sensors import HilSensorConfig

    return HilSensorConfig(noise="off", baro_noise_m=0.0, gps_noise_m=(0.0, 0.0), **kw)
