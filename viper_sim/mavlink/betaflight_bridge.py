"""Betaflight SITL flies the MuJoCo drones: one SITL process per drone, lockstep over UDP.

Packets (little-endian, C structs of ``target/SITL/target.h``):

- state, bridge -> SITL UDP 9003 + 10 i, ``fdm_packet``, 18 doubles (144 bytes):
  ``timestamp`` s (simulated time: the firmware's clock follows it), ``gyro[3]``, ``accel[3]``,
  ``quat[4]`` (w, x, y, z), ``velocity[3]``, ``position[3]``, ``pressure`` Pa;
- RC, bridge -> SITL UDP 9004 + 10 i, ``rc_packet``: ``timestamp`` double, 16 x uint16 channels
  (us, AETR then AUX1..12), sent every ``rc_period_s`` of simulated time;
- motors, SITL -> bridge UDP 9002 + 10 i, ``servo_packet``: 4 floats, 0..1 (PWM protocol:
  (pulse - mincommand) / 1000), in the PX4/ArduPilot quad X order (``sitl.c`` sends Betaflight's
  QUADX motors 2, 3, 4, 1 in that order): front-right, back-left, front-left, back-right, so
  ``hil_motors.motor_map(airframe, "betaflight")`` maps them onto the airframe's M1..M4.

Frame conventions of the state packet, read from ``sitl.c`` (``updateState``) and ``imu.c``
(what the firmware does with each field) and checked per axis by tests/test_hil_betaflight.py
against the firmware itself (MSP_RAW_IMU, MSP_ATTITUDE and the motor response):

- ``gyro``: body rates in FRD (x forward, y right, z down), rad/s. The firmware keeps
  (x, -y, -z): its own axes are x forward, y left, z up, roll positive right-side-down,
  pitch rate positive nose-down, yaw positive counter-clockwise seen from above.
- ``accel``: minus the specific force in those firmware axes (FLU), m/s^2: (0, 0, -9.81) at
  rest; the firmware negates all three (and scales 1 g to 256).
- ``quat``: body FRD -> world NED (w, x, y, z), as ArduPilot's JSON. The SITL build flips two
  terms of its rotation matrix so that this quaternion reads as Betaflight attitude: roll
  positive right-side-down, pitch positive nose-down, heading clockwise from north.
- ``velocity``: ENU m/s; ``position``: longitude, latitude (degrees) and altitude (m AMSL):
  what the virtual GPS reads (``USE_VIRTUAL_GPS``); the GPS feature is off in the whoop's
  configuration, so they are informative only.
- ``pressure``: Pa, ISA at the home altitude plus height.

Lockstep (a build with ``SIMULATOR_GYROPID_SYNC``): each step sends one state packet per drone,
waits for each drone's motor packet (the first up to ``first_answer_timeout_s``, then up to
``late_timeout_s`` of wall time; past it the step goes on with the last motor command and counts a
*late step*), applies the motors and advances the physics by one firmware PID period. A motor packet
that arrives late is taken as the next step's. On the packet clock (``SitlProcess(packet_clock=True)``,
the default for a flying SITL) the firmware's time is the packets', so a flight repeats exactly.
Without lockstep (a free-running build) the bridge paces itself at real time and flies the latest
motor packet.
"""

from __future__ import annotations

import math
import os
import select
import shutil
import socket
import struct
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from viper_sim.errors import ConfigError, LinkError
from viper_sim.mavlink.betaflight_build import PORT_STRIDE, SitlBuild, ports
from viper_sim.mavlink.frames import GeodeticHome, pressure_at_altitude
from viper_sim.mavlink.hil_motors import motor_map
from viper_sim.mavlink.hil_sensors import HilSensorConfig, HilSensors
from viper_sim.mavlink.px4_bridge import RealtimePacer
from viper_sim.typed_config import Checked, bounds

FDM = struct.Struct("<18d")
RC = struct.Struct("<d16H")
SERVO = struct.Struct("<4f")
RC_CHANNELS = 16
RC_MID, RC_MIN, RC_MAX = 1500, 1000, 2000
MAX_INSTANCE = 5000  # the highest port, UDP 9004 + 10 * 5000, stays below 65536


def instance_free(instance: int, host: str = "127.0.0.1") -> bool:
    """Whether every port of SITL ``instance`` can be bound now (nobody else uses that port set)."""
    p = ports(instance)
    socks = []
    try:
        for kind, port in ((socket.SOCK_DGRAM, p["pwm"]), (socket.SOCK_DGRAM, p["state"]),
                           (socket.SOCK_DGRAM, p["rc"]), (socket.SOCK_STREAM, p["cli"])):
            sk = socket.socket(socket.AF_INET, kind)
            socks.append(sk)
            sk.bind((host, port))
        return True
    except OSError:
        return False
    finally:
        for sk in socks:
            sk.close()


def free_instances(count: int, start: int = 0, host: str = "127.0.0.1") -> int:
    """The first instance number >= ``start`` from which ``count`` consecutive instances are free."""
    first = start
    while first + count - 1 <= MAX_INSTANCE:
        busy = [k for k in range(first, first + count) if not instance_free(k, host)]
        if not busy:
            return first
        first = busy[-1] + 1
    raise ConfigError(f"no {count} consecutive free Betaflight SITL port sets from instance {start} on.")


@dataclass(frozen=True)
class BetaflightBridgeConfig(Checked):
    WHAT = "betaflight bridge"

    host: str = "127.0.0.1"
    # drone i talks to SITL instance first_instance + i (ports + 10 (first + i))
    first_instance: int = field(default=0, metadata=bounds(0, MAX_INSTANCE))
    lockstep: bool = True
    # wall time to wait for a motor packet before the step goes on, s
    late_timeout_s: float = field(default=0.05, metadata=bounds(0, 60, lo_open=True))
    # wall time for a SITL's first answer: on the packet clock it answers the first state packet once its
    # virtual boot has run (a second of firmware time, well under a second of wall time on a quiet machine)
    first_answer_timeout_s: float = field(default=10.0, metadata=bounds(0, 600, lo_open=True))
    # a SITL late this many steps in a row has stopped answering: LinkError, not a flight that crawls on
    # at late_timeout_s a step (a CI run waited minutes so)
    max_late_in_a_row: int = field(default=200, metadata=bounds(1))
    # wait for every motor packet, however late (a packet-clock SITL answers each state packet once):
    # a wait past late_timeout_s counts a late step, past max_late_in_a_row of them is a LinkError
    strict_lockstep: bool = False
    # RC packets every 10 ms of simulated time (a 100 Hz receiver)
    rc_period_s: float = field(default=0.01, metadata=bounds(1e-4, 1))
    # simulated time per state packet: the PID period the firmware is configured for, s
    step_s: float = field(default=0.001, metadata=bounds(1e-4, 0.01))

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (isinstance(self.host, str) and self.host.startswith("127.")):
            raise ConfigError(f"betaflight bridge host must be a loopback address (127.x.x.x), got {self.host!r}.")


@dataclass
class BetaflightStats:
    state_packets: int = 0
    motor_packets: int = 0
    answered_steps: int = 0
    late_steps: int = 0  # no motor packet within late_timeout_s (lockstep)
    malformed: int = 0


# ---------------------------------------------------------------------------- packets
def fdm_packet(t: float, gyro_frd, accel_frd, quat_ned_frd, velocity_enu, lon_lat_alt, pressure_pa: float) -> bytes:
    """The state packet (frames in the module docstring). ``accel_frd`` is the accelerometer's
    specific force in FRD, (0, 0, -9.81) at rest; the packet carries minus it in FLU."""
    a0, a1, a2 = accel_frd
    return FDM.pack(t, *gyro_frd, -a0, a1, a2, *quat_ned_frd, *velocity_enu, *lon_lat_alt, pressure_pa)


def rc_packet(t: float, channels) -> bytes:
    ch = [int(min(max(round(c), 0), 65535)) for c in channels][:RC_CHANNELS]
    ch += [RC_MIN] * (RC_CHANNELS - len(ch))
    return RC.pack(t, *ch)


def parse_servo_packet(data: bytes):
    """(4,) motor outputs 0..1 in the quad X output order, or None (not a servo packet)."""
    if len(data) != SERVO.size:
        return None
    u = SERVO.unpack(data)
    if not all(math.isfinite(x) for x in u):
        return None
    return u


# ---------------------------------------------------------------------------- the SITL process
class SitlProcess:
    """One Betaflight SITL instance in its own working folder (its ``eeprom.bin`` lives there).

    ``packet_clock``: the firmware's time follows the state packets (a build with the ``packet_clock``
    patch; see betaflight_build): runs repeat exactly. Its main loop then waits, CLI and MSP included,
    whenever no state packet is due, so a SITL that is configured over its CLI, or asked over MSP
    between packets, runs on its wall clock (the default).
    """

    def __init__(self, build: SitlBuild, instance: int, workdir: str | os.PathLike, host: str = "127.0.0.1",
                 *, packet_clock: bool = False):
        if packet_clock and not build.packet_clock:
            raise ConfigError(f"Betaflight SITL {build.binary} was built without the packet_clock patch; rebuild "
                              f"it with `viper-sim firmware betaflight --force`.")
        if not host.startswith("127."):
            raise ConfigError(f"Betaflight SITL host must be a loopback address (127.x.x.x), got {host!r}: the "
                              f"patched SITL talks to 127.0.0.1 only.")
        self.build, self.instance, self.packet_clock = build, instance, packet_clock
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.ports = ports(instance)
        self.log_path = self.workdir / "sitl.log"
        cmd = [str(build.binary), host, str(PORT_STRIDE * instance)] + (["packet-clock"] if packet_clock else [])
        if shutil.which("stdbuf"):  # its stdout is block-buffered into a file otherwise
            cmd = ["stdbuf", "-oL", "-eL", *cmd]
        self._log = open(self.log_path, "ab")
        self._log_start = self._log.tell()
        try:
            self.proc = subprocess.Popen(cmd, cwd=self.workdir, stdout=self._log, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL)
        except OSError as exc:
            self._log.close()
            raise ConfigError(f"cannot start Betaflight SITL {build.binary}: {exc.strerror or exc}.") from None

    def wait_ready(self, timeout_s: float = 10.0) -> None:
        """Until its log says the CLI/MSP TCP port is bound (a probing connection would take the
        UART's one client slot: the SITL drops a second connection while it still counts the first)."""
        deadline = time.monotonic() + timeout_s
        bound = f"bind port {self.ports['cli']} for UART1\n".encode()
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise LinkError(f"Betaflight SITL instance {self.instance} exited with code {self.proc.returncode} "
                                f"(log {self.log_path}).")
            try:
                if bound in self.log_path.read_bytes()[self._log_start:]:
                    return
            except OSError:
                pass
            time.sleep(0.02)
        raise LinkError(f"Betaflight SITL instance {self.instance} did not open TCP {self.ports['cli']} within "
                        f"{timeout_s:g} s (log {self.log_path}).")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=3)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=3)
        self._log.close()


# ---------------------------------------------------------------------------- the bridge
@dataclass
class BetaflightVehicle:
    index: int
    instance: int
    sensors: HilSensors
    pwm_sock: socket.socket
    state_addr: tuple
    rc_addr: tuple
    outputs: tuple = (0.0, 0.0, 0.0, 0.0)  # latest motor packet, quad X output order
    thrusts: np.ndarray = field(default_factory=lambda: np.zeros(4))
    channels: list = field(default_factory=lambda: [RC_MID, RC_MID, RC_MIN, RC_MID] + [RC_MIN] * 12)
    stats: BetaflightStats = field(default_factory=BetaflightStats)
    answered: bool = False
    engaged: bool = False  # has answered at least once: waited for from then on
    late_in_a_row: int = 0  # consecutive steps with no motor packet in time (see max_late_in_a_row)

    def fileno(self) -> int:
        return self.pwm_sock.fileno()


class BetaflightBridge:
    """Lockstep bridge between a ``MultiDroneSim`` and one Betaflight SITL per drone."""

    def __init__(self, sim, config: BetaflightBridgeConfig | None = None, sensor_config: HilSensorConfig | None = None,
                 home: GeodeticHome | None = None, *, clock=time.monotonic, sleep=time.sleep):
        self.sim = sim
        self.config = cfg = config or BetaflightBridgeConfig()
        self.home = home or GeodeticHome()
        self.clock = clock
        self.physics_per_step = int(round(cfg.step_s / sim.dt))
        if self.physics_per_step < 1 or not math.isclose(self.physics_per_step * sim.dt, cfg.step_s, rel_tol=1e-6):
            raise ConfigError(f"betaflight bridge step_s {cfg.step_s:g} s must be a whole number of physics steps "
                              f"({sim.dt:g} s).")
        self.motors = motor_map(sim.airframe, "betaflight")
        if self.motors.spin_reversed:
            raise ConfigError(f"airframe {sim.airframe.name!r}: its props turn opposite to Betaflight's QUADX "
                              f"(props in); use an airframe with front-right counter-clockwise, such as whoop75.")
        # white IMU noise by default: a real gyro is never exactly still (and an axis that is wrong shows)
        self.sensor_config = scfg = sensor_config or HilSensorConfig(gps=False, noise="white")
        self.pacer = RealtimePacer(cfg.step_s, clock, sleep)
        self.send_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicles: list[BetaflightVehicle] = []
        try:
            for i in range(sim.n):
                inst = cfg.first_instance + i
                p = ports(inst)
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                try:
                    sock.bind((cfg.host, p["pwm"]))
                except OSError as exc:
                    sock.close()
                    raise ConfigError(f"betaflight bridge cannot listen on udp {cfg.host}:{p['pwm']} "
                                      f"(SITL instance {inst}'s motor port): {exc.strerror or exc}.") from None
                sock.setblocking(False)
                self.vehicles.append(BetaflightVehicle(i, inst, HilSensors(sim, i, self.home, scfg), sock,
                                                       (cfg.host, p["state"]), (cfg.host, p["rc"])))
        except Exception:
            self.close()
            raise
        self.steps = 0
        self._thrusts = np.zeros((sim.n, 4))
        self._next_rc = 0.0
        # roll sign of the gyro sent (tests flip it to show the frame test is not tautological)
        self.gyro_sign = (1.0, 1.0, 1.0)

    # ------------------------------------------------------------------ RC
    def set_rc(self, i: int, channels) -> None:
        """Drone i's RC channels (us; AETR, AUX1..), sent with the next RC packet."""
        ch = list(channels)[:RC_CHANNELS]
        self.vehicles[i].channels = ch + [RC_MIN] * (RC_CHANNELS - len(ch))

    @property
    def rc_due(self) -> bool:
        """The next step sends an RC packet (the pilot computes its channels only then)."""
        return self.sim.time + 1e-9 >= self._next_rc

    def _send_rc(self, t: float) -> None:
        for v in self.vehicles:
            self._sendto(rc_packet(t, v.channels), v.rc_addr)

    # ------------------------------------------------------------------ state
    def _state(self, v: BetaflightVehicle, t: float) -> bytes:
        s = v.sensors
        s.sample_imu(self.config.step_s)
        _, vel_ned, q, _ = s.truth_ned()
        p = self.sim.truth_view().position[v.index]
        lat, lon, alt = self.home.enu_to_geodetic(p)
        g = s._gyro
        gs = self.gyro_sign
        return fdm_packet(t, (g[0] * gs[0], g[1] * gs[1], g[2] * gs[2]), s._accel, q,
                          (float(vel_ned[1]), float(vel_ned[0]), -float(vel_ned[2])), (lon, lat, alt),
                          pressure_at_altitude(alt) * 100.0)

    def _sendto(self, data: bytes, addr) -> None:
        try:
            self.send_sock.sendto(data, addr)
        except OSError:
            pass  # nobody listening yet (ICMP unreachable): the SITL is still starting

    def _read(self, v: BetaflightVehicle) -> None:
        while True:
            try:
                data = v.pwm_sock.recv(256)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            u = parse_servo_packet(data)
            if u is None:
                v.stats.malformed += 1
                continue
            v.stats.motor_packets += 1
            v.outputs = u
            v.answered = v.engaged = True

    # ------------------------------------------------------------------ one step
    def step(self) -> None:
        """Send the state (and RC when due), wait for the motors (lockstep) or pace, step the physics."""
        t = self.sim.time
        if self.rc_due:
            self._send_rc(t)
            self._next_rc = t + self.config.rc_period_s
        lockstep = self.config.lockstep
        if not lockstep:
            self.pacer.wait()
        for v in self.vehicles:
            v.answered = False
            self._sendto(self._state(v, t), v.state_addr)
            v.stats.state_packets += 1
        if lockstep:
            self._wait()
        else:
            for v in self.vehicles:
                self._read(v)
        for v in self.vehicles:
            v.thrusts = self.motors.thrusts_from_unit(v.outputs)
            self._thrusts[v.index] = v.thrusts
        self.sim.set_thrusts(self._thrusts)
        self.sim.step(self.physics_per_step)
        self.steps += 1

    def _wait(self) -> None:
        waiting = [v for v in self.vehicles if v.engaged]
        if len(waiting) < len(self.vehicles):
            # a SITL's first answer: every state packet is answered from the first on (strict lockstep,
            # and on the packet clock the same packets in the same order every run), so wait for it
            deadline = self.clock() + self.config.first_answer_timeout_s
            for v in self.vehicles:
                while not v.engaged:
                    remaining = deadline - self.clock()
                    if remaining <= 0:
                        raise LinkError(f"Betaflight SITL of drone {v.index} did not answer its first state packet "
                                        f"within {self.config.first_answer_timeout_s:g} s.")
                    r, _, _ = select.select([v], [], [], remaining)
                    if r:
                        self._read(v)
        cfg = self.config
        start = self.clock()
        deadline = start + cfg.late_timeout_s
        # strict: the step waits on past the deadline (counting a late step), up to all the late
        # timeouts a SITL may miss in a row; going on without the answer would pair the next state
        # packet with this one's answer
        give_up = start + cfg.late_timeout_s * cfg.max_late_in_a_row if cfg.strict_lockstep else deadline
        while True:
            pending = [v for v in waiting if not v.answered]
            if not pending:
                break
            now = self.clock()
            if now >= give_up:
                break
            ready, _, _ = select.select(pending, [], [], (deadline if now < deadline else give_up) - now)
            for v in ready:
                self._read(v)
        late = self.clock() > deadline
        for v in waiting:
            if v.answered:
                v.stats.answered_steps += 1
                v.late_in_a_row = 0
                if late and cfg.strict_lockstep:
                    v.stats.late_steps += 1
            elif cfg.strict_lockstep:
                raise LinkError(f"Betaflight SITL of drone {v.index} stopped answering: no motor packet within "
                                f"{give_up - start:g} s of its state packet.")
            else:
                v.stats.late_steps += 1
                v.late_in_a_row += 1
                if v.late_in_a_row >= self.config.max_late_in_a_row:
                    raise LinkError(f"Betaflight SITL of drone {v.index} stopped answering: {v.late_in_a_row} "
                                    f"state packets in a row got no motor packet within "
                                    f"{self.config.late_timeout_s:g} s.")

    def run(self, duration_s: float | None = None, *, stop=None, status_every_s: float = 0.0, on_status=None,
            before_step=None) -> None:
        """Step until ``duration_s`` of simulated time has passed or ``stop`` is set; ``before_step(bridge)``
        runs before every step (the position controller setting RC)."""
        t_end = None if duration_s is None else self.sim.time + duration_s - 0.5 * self.config.step_s
        next_status = self.clock() + status_every_s
        while (t_end is None or self.sim.time < t_end) and not (stop is not None and stop.is_set()):
            if before_step is not None:
                before_step(self)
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
            state = "answering" if v.engaged else "waiting"
            armed = "spinning" if max(v.outputs) > 0 else "idle"
            lines.append(f"betaflight[{v.index}] udp {v.state_addr[1]} t={self.sim.time:7.2f}s {state} {armed} "
                         f"pos ENU ({p[0]:+.2f}, {p[1]:+.2f}, {p[2]:+.2f}) m state={s.state_packets} "
                         f"motors={s.motor_packets} late={s.late_steps} malformed={s.malformed}")
        return lines

    def close(self) -> None:
        for v in self.vehicles:
            v.pwm_sock.close()
        self.send_sock.close()

    def __enter__(self) -> "BetaflightBridge":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["BetaflightBridge", "BetaflightBridgeConfig", "BetaflightStats", "SitlProcess", "fdm_packet",
           "instance_free", "free_instances",
           "rc_packet", "parse_servo_packet", "FDM", "RC", "SERVO"]
