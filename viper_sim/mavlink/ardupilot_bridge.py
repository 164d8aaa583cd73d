"""ArduPilot's SITL JSON interface (``sim_vehicle.py -f JSON:127.0.0.1``): the MuJoCo drones as its physics.

Vehicle i listens on UDP ``port_base + 10 i`` (9002, 9012, ...: ArduPilot instance ``-I i``
sends there). In: the servo packet, little-endian, ``uint16 magic, uint16 frame_rate,
uint32 frame_count, uint16 pwm[16]`` (40 bytes, magic 18458) or ``pwm[32]`` (72 bytes, magic
29569, ``SERVO_32_ENABLE``). Out, for every servo packet, one JSON line to the address the
packet came from: ``timestamp`` (s), ``imu.gyro`` (rad/s FRD), ``imu.accel_body`` (m/s^2 FRD,
about (0, 0, -9.81) at rest), ``position`` and ``velocity`` (NED m, m/s, from the ENU origin),
``quaternion`` (w, x, y, z, FRD -> NED) and ``rng_1`` (m, downward rangefinder; -1 invalid).

Lockstep by frame count, as ArduPilot's own JSON examples do it:

- the next frame (count + 1): apply the PWM, advance the physics by 1 / frame_rate, reply;
- a gap (frames lost): counted as missed, then handled as the next frame;
- the same count again (ArduPilot re-sends a frame when no reply came for a while): counted
  as repeated, the physics does not advance, the last reply is sent again;
- a lower count: ArduPilot restarted; counted as a reset, the drone goes back to its start.

Packets of another size, magic or a zero frame rate are dropped and counted as malformed (no
reply). With several vehicles in one scene, the physics advances once all vehicles that are
talking have sent their next frame, or ``late_timeout_s`` after the first one did (then the
others' missing frames are counted as late steps and they fly on their last PWM).

The JSON timestamp is frame time (frames x 1 / frame_rate); the physics follows it in whole
steps of its own timestep (default 1 / 1200 s, ArduPilot's default ``SIM_RATE_HZ``).
"""

from __future__ import annotations

import json
import math
import select
import socket
import struct
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np

from viper_sim.errors import ConfigError
from viper_sim.mavlink.frames import GeodeticHome
from viper_sim.mavlink.hil_motors import PWM_MIN, motor_map
from viper_sim.mavlink.hil_sensors import HilSensorConfig, HilSensors
from viper_sim.typed_config import Checked, bounds

MAGIC_16, MAGIC_32 = 18458, 29569
SERVO_16 = struct.Struct("<HHI16H")  # 40 bytes
SERVO_32 = struct.Struct("<HHI32H")  # 72 bytes
DEFAULT_PHYSICS_DT = 1.0 / 1200.0


@dataclass(frozen=True)
class ArduPilotBridgeConfig(Checked):
    WHAT = "ardupilot bridge"

    host: str = "127.0.0.1"
    port_base: int = field(default=9002, metadata=bounds(1, 65000))  # vehicle i listens on port_base + 10 i
    # several vehicles: wait this long for the others' frames, s
    late_timeout_s: float = field(default=0.25, metadata=bounds(0, 60, lo_open=True))


@dataclass
class ServoPacket:
    frame_rate: int
    frame_count: int
    pwm: tuple


def parse_servo_packet(data: bytes) -> ServoPacket | None:
    """A servo packet, or None when ``data`` is not one (size, magic, zero frame rate)."""
    if len(data) == SERVO_16.size:
        magic, rate, count, *pwm = SERVO_16.unpack(data)
        ok = magic == MAGIC_16
    elif len(data) == SERVO_32.size:
        magic, rate, count, *pwm = SERVO_32.unpack(data)
        ok = magic == MAGIC_32
    else:
        return None
    if not ok or rate == 0:
        return None
    return ServoPacket(rate, count, tuple(pwm))


@dataclass
class ArduPilotStats:
    frames: int = 0  # servo packets that advanced the vehicle
    missed_frames: int = 0  # frame counts skipped over
    repeated_frames: int = 0  # the same count again: reply repeated, no physics step
    resets: int = 0  # the count went back: ArduPilot restarted, drone back at its start
    malformed: int = 0  # dropped packets
    late_steps: int = 0  # several vehicles: the physics went ahead without this one's frame
    replies: int = 0


class ArduPilotVehicle:
    def __init__(self, index: int, host: str, port: int, sensors: HilSensors, motors):
        self.index, self.sensors, self.motors = index, sensors, motors
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise ConfigError(f"ardupilot bridge cannot listen on udp {host}:{port}: {exc.strerror or exc}.") from None
        self.sock.setblocking(False)
        self.address = f"udp:{host}:{port}"
        self.stats = ArduPilotStats()
        self.peer = None  # where the last servo packet came from
        self.last_frame: int | None = None
        self.pending: ServoPacket | None = None  # a new frame waiting for the physics step
        self.owed_repeats = 0  # repeated frames not yet answered (answered with the latest reply, no step)
        self.last_reply: bytes | None = None
        self.thrusts = np.zeros(4)
        self.frame_rate = 0
        self.reset_requested = False
        self.last_packet_wall = -math.inf

    def fileno(self) -> int:
        return self.sock.fileno()

    def receive(self, now: float) -> None:
        """Read every waiting datagram and sort it as next / missed / repeated / reset / malformed."""
        while True:
            try:
                data, addr = self.sock.recvfrom(256)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable from an earlier reply
                continue
            pkt = parse_servo_packet(data)
            if pkt is None:
                self.stats.malformed += 1
                continue
            self.peer = addr
            self.last_packet_wall = now
            last = self.last_frame
            if last is not None and pkt.frame_count == last:
                self.stats.repeated_frames += 1
                self.owed_repeats += 1
                continue
            if last is not None and pkt.frame_count < last:
                self.stats.resets += 1
                self.reset_requested = True
            elif last is not None and pkt.frame_count > last + 1:
                self.stats.missed_frames += pkt.frame_count - last - 1
            if self.pending is not None:  # two new frames before a step: the newer one wins
                self.stats.missed_frames += 1
            self.last_frame = pkt.frame_count
            self.pending = pkt
            self.frame_rate = pkt.frame_rate

    def reply(self, payload: bytes) -> None:
        self.last_reply = payload
        self._send(payload)

    def _send(self, payload: bytes) -> None:
        if self.peer is None:
            return
        try:
            self.sock.sendto(payload, self.peer)
            self.stats.replies += 1
        except OSError:
            pass

    def pay_repeats(self) -> None:
        """Answer repeated frames with the latest reply (after the pending frame's own, if any)."""
        if self.pending is not None or self.last_reply is None:
            return
        for _ in range(self.owed_repeats):
            self._send(self.last_reply)
        self.owed_repeats = 0

    def close(self) -> None:
        self.sock.close()


class ArduPilotBridge:
    """ArduPilot JSON bridge for every drone of ``sim`` (a ``MultiDroneSim``)."""

    def __init__(self, sim, config: ArduPilotBridgeConfig | None = None, sensor_config: HilSensorConfig | None = None,
                 home: GeodeticHome | None = None, *, clock=time.monotonic):
        self.sim = sim
        self.config = cfg = config or ArduPilotBridgeConfig()
        self.home = home or GeodeticHome()
        self.clock = clock
        motors = motor_map(sim.airframe, "ardupilot")
        self.vehicles: list[ArduPilotVehicle] = []
        try:
            for i in range(sim.n):
                sensors = HilSensors(sim, i, self.home, sensor_config or HilSensorConfig())
                self.vehicles.append(ArduPilotVehicle(i, cfg.host, cfg.port_base + 10 * i, sensors, motors))
        except Exception:
            self.close()
            raise
        self.frame_time = 0.0  # s, the JSON timestamp
        self.steps = 0
        self._imu_time = sim.time
        self._range_due = [v.sensors.range_due for v in self.vehicles]
        self._thrusts = np.zeros((sim.n, 4))
        self._first_pending_wall: float | None = None

    # ------------------------------------------------------------------ stepping
    def poll(self, timeout_s: float = 0.05) -> bool:
        """Wait up to ``timeout_s`` for servo packets and answer them; True if the physics stepped."""
        now = self.clock()
        ready, _, _ = select.select(self.vehicles, [], [], max(timeout_s, 0.0))
        now = self.clock()
        for v in ready:
            v.receive(now)
        pending = [v for v in self.vehicles if v.pending is not None]
        if not pending:
            self._pay_repeats()
            return False
        if self._first_pending_wall is None:
            self._first_pending_wall = now
        # vehicles that talked within the last few timeouts are waited for; silent ones are not
        talking = [v for v in self.vehicles if now - v.last_packet_wall < 4 * self.config.late_timeout_s]
        if len(pending) < len(talking) and now - self._first_pending_wall < self.config.late_timeout_s:
            self._pay_repeats()
            return False
        for v in talking:
            if v.pending is None:
                v.stats.late_steps += 1
        self._step(pending)
        self._first_pending_wall = None
        self._pay_repeats()
        return True

    def _pay_repeats(self) -> None:
        for v in self.vehicles:
            if v.owed_repeats:
                v.pay_repeats()

    def _step(self, pending: list[ArduPilotVehicle]) -> None:
        for v in pending:
            if v.reset_requested:
                self._reset_drone(v.index)
                v.reset_requested = False
            v.thrusts = v.motors.thrusts_from_pwm(v.pending.pwm)
            v.stats.frames += 1
        rate = pending[0].pending.frame_rate
        self.frame_time += 1.0 / rate
        for v in self.vehicles:
            self._thrusts[v.index] = v.thrusts
        self.sim.set_thrusts(self._thrusts)
        dt = self.sim.dt
        n_steps = int(math.floor((self.frame_time - self.sim.time) / dt + 0.5))
        if n_steps > 0:
            self.sim.step(n_steps)
            elapsed = self.sim.time - self._imu_time
            self._imu_time = self.sim.time
            for v in self.vehicles:
                v.sensors.read_imu(elapsed)
        t = self.frame_time
        for v, due in zip(self.vehicles, self._range_due):
            if due(t):
                v.sensors.read_range()
        for v in pending:
            frame = v.sensors.ardupilot_frame(round(t, 6))
            v.reply(("\n" + json.dumps(frame, separators=(",", ":")) + "\n").encode("ascii"))
            v.pending = None
        self.steps += 1

    def _reset_drone(self, i: int) -> None:
        """Drone i back to its start at rest, motors off (ArduPilot restarted)."""
        sim, scene = self.sim, self.sim.scene
        qa, va = int(scene.qpos_adr[i]), int(scene.qvel_adr[i])
        sim.data.qpos[qa:qa + 7] = [*scene.starts[i], 1.0, 0.0, 0.0, 0.0]
        sim.data.qvel[va:va + 6] = 0.0
        act = scene.actuator_ids[i]
        sim.data.ctrl[act] = 0.0
        sim.data.act[sim.model.actuator_actadr[act]] = 0.0
        if sim.crashed[i]:
            sim.crashed[i] = False
        mujoco.mj_forward(sim.model, sim.data)
        self.vehicles[i].thrusts = np.zeros(4)
        self.vehicles[i].sensors.reset()

    def run(self, duration_s: float | None = None, *, stop=None, status_every_s: float = 0.0, on_status=None) -> None:
        """Answer servo packets until ``duration_s`` of frame time has passed, ``stop`` is set, or Ctrl-C."""
        t_end = None if duration_s is None else self.frame_time + duration_s - 1e-9
        next_status = self.clock() + status_every_s
        while (t_end is None or self.frame_time < t_end) and not (stop is not None and stop.is_set()):
            self.poll(0.05)
            if on_status is not None and status_every_s > 0 and self.clock() >= next_status:
                next_status += status_every_s
                on_status(self.status_lines())

    def status_lines(self) -> list[str]:
        truth = self.sim.truth()
        lines = []
        for v in self.vehicles:
            p = truth.position[v.index]
            s = v.stats
            state = "connected" if v.peer is not None else "waiting"
            armed = "armed" if np.any(v.thrusts > 0) else "idle"
            lines.append(f"ardupilot[{v.index}] {v.address} t={self.frame_time:7.2f}s {state} {armed} "
                         f"pos ENU ({p[0]:+.2f}, {p[1]:+.2f}, {p[2]:+.2f}) m late={s.late_steps} "
                         f"missed={s.missed_frames} repeated={s.repeated_frames} resets={s.resets} "
                         f"malformed={s.malformed}")
        return lines

    def close(self) -> None:
        for v in self.vehicles:
            v.close()

    def __enter__(self) -> "ArduPilotBridge":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["ArduPilotBridge", "ArduPilotBridgeConfig", "ArduPilotStats", "ServoPacket", "parse_servo_packet",
           "MAGIC_16", "MAGIC_32", "PWM_MIN", "DEFAULT_PHYSICS_DT"]
