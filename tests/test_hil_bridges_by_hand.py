"""The HIL bridges' packet handling by hand (mavlink/px4_bridge.py, mavlink/ardupilot_bridge.py): PX4's
HIL_ACTUATOR_CONTROLS frames decoded exactly (MAVLink 2 trailing-zero truncation, CRC, incompatibility flags, message
id), the armed gate and lockstep answer matching on a PX4 vehicle's port (a stand-in port, no socket), ArduPilot's
servo packets by size and magic, and its frame sequencing (next, repeated, missed, reset, malformed) over loopback UDP.

Expected values come from the MAVLink 2 frame layout and the SITL servo packet format (magic 18458 / 29569, 16 or 32
PWM words), written here by hand.
"""

from __future__ import annotations

import socket
import struct
import time

import numpy as np
import pytest
from pymavlink.generator.mavcrc import x25crc

from viper_sim.errors import ConfigError
from viper_sim.mavlink import px4_bridge as pb
from viper_sim.mavlink.ardupilot_bridge import ArduPilotBridgeConfig, ArduPilotVehicle, parse_servo_packet
from viper_sim.mavlink.hil_motors import motor_map
from viper_sim.mavlink.link import mavutil
from viper_sim.mavlink.px4_bridge import Px4BridgeConfig, Px4Vehicle, RealtimePacer, decode_actuator_frame

mavlink = mavutil.mavlink
PX4 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def actuator_frame(t_us, controls, mode, flags) -> bytes:
    return PX4.hil_actuator_controls_encode(t_us, list(controls) + [0.0] * (16 - len(controls)), mode, flags).pack(PX4)


# --- PX4: HIL_ACTUATOR_CONTROLS ---------------------------------------------------------------------------------------
def test_actuator_frames_decode_exactly():
    frame = actuator_frame(123456789, [0.1, 0.2, 0.3, 0.4], 128 | 1, 1)
    t, flags, controls, mode = decode_actuator_frame(frame)
    assert (t, flags, mode) == (123456789, 1, 129)
    assert controls == pytest.approx((0.1, 0.2, 0.3, 0.4) + (0.0,) * 12, abs=1e-7)   # float32
    assert len(controls) == 16


def test_a_frame_truncated_by_mavlink2_is_zero_filled():
    # MAVLink 2 drops trailing zero bytes of the payload: all-zero controls, mode and flags leave only the time
    frame = actuator_frame(5, [0.0], 0, 0)
    assert frame[1] < 81                                   # payload length: shorter than the full 81 bytes
    assert decode_actuator_frame(frame) == (5, 0, (0.0,) * 16, 0)
    frame = actuator_frame(7, [0.0] * 15 + [0.5], 0, 0)   # the last control set: mode/flags zero, truncated after it
    assert decode_actuator_frame(frame)[2][15] == 0.5


def test_frames_that_are_not_one_valid_unsigned_actuator_frame_are_refused():
    good = actuator_frame(1, [0.5] * 4, 128, 1)
    assert decode_actuator_frame(good) is not None
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    assert decode_actuator_frame(bytes(bad_crc)) is None
    bad_payload = bytearray(good)
    bad_payload[15] ^= 0x01                                # a flipped payload bit fails the CRC
    assert decode_actuator_frame(bytes(bad_payload)) is None
    signed = bytearray(good)
    signed[2] = 1                                          # incompat flag: signed
    assert decode_actuator_frame(bytes(signed)) is None
    # the flag set and the checksum made right for it (but no signature): still not an unsigned frame
    crc = x25crc(bytes(signed[1:-2]))
    crc.accumulate(bytes([mavlink.MAVLink_hil_actuator_controls_message.crc_extra]))
    signed[-2:] = struct.pack("<H", crc.crc)
    assert decode_actuator_frame(bytes(signed)) is None
    resealed = bytearray(signed)
    resealed[2] = 0                                        # the same frame unsigned, checksum made right: decoded
    crc = x25crc(bytes(resealed[1:-2]))
    crc.accumulate(bytes([mavlink.MAVLink_hil_actuator_controls_message.crc_extra]))
    resealed[-2:] = struct.pack("<H", crc.crc)
    assert decode_actuator_frame(bytes(resealed)) == decode_actuator_frame(good)
    v1 = bytearray(good)
    v1[0] = 0xFE                                           # MAVLink 1 start byte
    assert decode_actuator_frame(bytes(v1)) is None
    assert decode_actuator_frame(good + b"\x00") is None   # one byte more than the frame
    assert decode_actuator_frame(good[:-1]) is None
    assert decode_actuator_frame(good[:11]) is None        # shorter than any frame
    other = PX4.heartbeat_encode(2, 12, 0, 0, 3).pack(PX4)
    assert decode_actuator_frame(other) is None            # another message id


class Port:
    """A PX4 vehicle's port that hands out queued reads."""

    def __init__(self, reads):
        self.reads, self.conn, self.dropped = list(reads), object(), 0

    def recv(self):
        return self.reads.pop(0) if self.reads else pb._NO_DATA

    def drop(self):
        self.dropped += 1

    def fileno(self):
        return -1


def px4_vehicle(reads) -> Px4Vehicle:
    return Px4Vehicle(0, Port(reads), motor_map("x500", "px4"), None, 1, 51)


def test_thrust_only_when_armed_and_answers_matched_by_time():
    v = px4_vehicle([actuator_frame(1000, [0.5, 0.5, 0.5, 0.5], 0, 1)])
    v.read(sent_us=1000)
    assert not v.armed and v.thrusts.tolist() == [0.0] * 4              # disarmed: no thrust whatever it sends
    assert v.peer_lockstep and v.engaged and v.answered and v.times_match
    assert v.stats.actuator_msgs == 1
    v = px4_vehicle([actuator_frame(2000, [1.0, 0.5, 0.25, 0.0], 128, 0), actuator_frame(1500, [1.0] * 4, 128, 0)])
    v.read(sent_us=2000)
    assert v.armed and not v.peer_lockstep
    assert v.thrusts == pytest.approx([13.0, 0.0, 6.5, 3.25])            # outputs 1..4 -> M1, M3, M4, M2
    v.answered = False
    v.read(sent_us=3000)                                                  # stamped before the step: stale
    assert not v.answered and v.stats.actuator_msgs == 2
    # a peer that never stamps with the step's time: any answer counts
    v = px4_vehicle([actuator_frame(10, [0.0] * 4, 0, 0)])
    v.read(sent_us=5000)
    assert v.answered and not v.times_match


def test_reads_that_are_nothing_garbage_or_a_hang_up():
    v = px4_vehicle([pb._NO_DATA])
    v.read(sent_us=0)
    assert v.stats.disconnects == 0 and v.stats.actuator_msgs == 0
    v = px4_vehicle([b"\xfd\x05garbage-garbage"])
    v.read(sent_us=0)
    assert v.stats.actuator_msgs == 0 and v.stats.disconnects == 0
    v = px4_vehicle([b""])                                                # the peer closed its end
    v.command = (1.0,) * 16
    v.read(sent_us=0)
    assert v.stats.disconnects == 1 and v.port.dropped == 1 and v.command == (0.0,) * 16
    # two frames in one read go through the parser; each counts
    two = actuator_frame(1, [0.1] * 4, 128, 1) + actuator_frame(2, [0.2] * 4, 128, 1)
    v = px4_vehicle([two])
    v.read(sent_us=2)
    assert v.stats.actuator_msgs == 2 and v.command[0] == pytest.approx(0.2)


def test_bridge_configs():
    c = Px4BridgeConfig()
    assert (c.host, c.port_base, c.lockstep, c.system_id, c.component_id) == ("127.0.0.1", 4560, True, 1, 51)
    with pytest.raises(ConfigError) as err:
        Px4BridgeConfig(serial="udpin:127.0.0.1:14550", lockstep=False)
    assert str(err.value) == ("px4 bridge serial must be a serial connection such as 'serial:/dev/ttyACM0:921600', "
                              "got 'udpin:127.0.0.1:14550'.")
    with pytest.raises(ConfigError, match=r"set lockstep to false \(--realtime\)"):
        Px4BridgeConfig(serial="/dev/ttyACM0:921600")
    a = ArduPilotBridgeConfig()
    assert (a.host, a.port_base, a.late_timeout_s) == ("127.0.0.1", 9002, 0.25)
    with pytest.raises(ConfigError):
        ArduPilotBridgeConfig(late_timeout_s=0.0)                          # open at 0
    with pytest.raises(ConfigError):
        Px4BridgeConfig(port_base=65001)


def test_realtime_pacer_sleeps_exactly_the_rest_of_the_period():
    t = [8.0]                                 # binary fractions throughout: the boundary is exact
    slept = []

    def sleep(s):
        slept.append(s)
        t[0] += s

    p = RealtimePacer(0.25, lambda: t[0], sleep, max_lag=0.5)
    p.wait()                                  # the first step goes at once; the next is due at 8.25
    assert slept == []
    t[0] += 0.125
    p.wait()                                  # 0.125 early: sleeps the rest; the next is due at 8.5
    assert slept == [0.125] and p.slept_s == 0.125
    t[0] = 9.0                                # 0.5 behind: exactly the lag allowed, caught up, not dropped
    p.wait()
    assert p.overruns == 0 and len(slept) == 1
    t[0] = 10.125                             # due at 8.75: 1.375 s behind, more than the lag
    p.wait()
    assert p.overruns == 1                    # the backlog dropped, counted
    p.wait()
    assert slept[-1] == 0.25                  # and paced from now: one period
    p.restart()
    t[0] += 5.0
    p.wait()                                  # after a restart: no backlog at all
    assert p.overruns == 1


# --- ArduPilot: servo packets ----------------------------------------------------------------------------------------
def servo16(count, rate=400, pwm=None, magic=18458):
    return struct.pack("<HHI16H", magic, rate, count, *(pwm or [1000 + i for i in range(16)]))


def test_servo_packets_by_size_and_magic():
    p = parse_servo_packet(servo16(9, rate=1200))
    assert (p.frame_rate, p.frame_count, p.pwm) == (1200, 9, tuple(1000 + i for i in range(16)))
    p32 = parse_servo_packet(struct.pack("<HHI32H", 29569, 400, 2 ** 32 - 1, *range(2000, 2032)))
    assert p32.frame_count == 2 ** 32 - 1 and p32.pwm[-1] == 2031 and len(p32.pwm) == 32
    assert parse_servo_packet(servo16(1, magic=29569)) is None            # a 32-channel magic in 16 channels
    assert parse_servo_packet(struct.pack("<HHI32H", 18458, 400, 1, *([1500] * 32))) is None
    assert parse_servo_packet(servo16(1, rate=0)) is None
    assert parse_servo_packet(servo16(1, rate=1)).frame_rate == 1
    assert parse_servo_packet(servo16(1)[:-1]) is None and parse_servo_packet(servo16(1) + b"\0") is None
    assert parse_servo_packet(b"") is None


def test_servo_frame_sequencing_over_loopback():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    v = ArduPilotVehicle(0, "127.0.0.1", port, None, motor_map("x500", "ardupilot"))
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        def deliver(*packets):
            for pkt in packets:
                out.sendto(pkt, ("127.0.0.1", port))
            time.sleep(0.05)
            v.receive(now=1.0)

        deliver(servo16(10))
        assert v.pending.frame_count == 10 and v.last_frame == 10 and v.frame_rate == 400
        assert v.stats.missed_frames == 0 and v.peer is not None
        v.pending = None                                           # the physics step took it
        deliver(servo16(10))                                       # the same frame again: a repeat, no step
        assert v.pending is None and v.stats.repeated_frames == 1 and v.owed_repeats == 1
        deliver(servo16(13))                                       # 11 and 12 never came
        assert v.stats.missed_frames == 2 and v.pending.frame_count == 13
        deliver(servo16(14))                                       # before the step took 13: 13 is lost
        assert v.stats.missed_frames == 3 and v.pending.frame_count == 14
        v.pending = None
        deliver(servo16(3))                                        # the count went back: ArduPilot restarted
        assert v.stats.resets == 1 and v.reset_requested and v.last_frame == 3
        deliver(b"nonsense", servo16(4, rate=0))
        assert v.stats.malformed == 2 and v.pending.frame_count == 3
        assert v.address == f"udp:127.0.0.1:{port}" and v.last_packet_wall == 1.0
        # repeats are answered with the latest reply once no frame waits
        v.pending, v.last_reply = None, b"{}"
        sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sink.bind(("127.0.0.1", 0))
        v.peer = sink.getsockname()
        v.owed_repeats = 2
        v.pay_repeats()
        assert v.owed_repeats == 0 and v.stats.replies == 2
        sink.close()
        assert np.all(v.thrusts == 0)
    finally:
        out.close()
        v.close()
    with pytest.raises(ConfigError, match="ardupilot bridge cannot listen on udp 127.0.0.1:"):
        busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        busy.bind(("127.0.0.1", 0))
        try:
            ArduPilotVehicle(0, "127.0.0.1", busy.getsockname()[1], None, None)
        finally:
            busy.close()


# --- fifth session (issue 27 mutation survivors) ----------------------------------------------------------------------


def test_the_serial_lockstep_refusal_in_full():
    with pytest.raises(ConfigError) as err:
        Px4BridgeConfig(serial="/dev/ttyACM0:921600")
    assert str(err.value) == "px4 bridge over serial (HITL) runs in real time: set lockstep to false (--realtime)."


def test_the_framer_trims_only_trailing_zero_bytes_as_pymavlink_does():
    # HEARTBEAT's wire order ends with mavlink_version: 88 is b"X", a byte a wrong trim set could also strip
    for version, status in ((88, 3), (0, 0), (3, 88)):
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=51)
        want = mav.heartbeat_encode(2, 12, 0, 0, status, version).pack(mav)
        got = pb.Mav2Framer(1, 51).pack(mavlink.MAVLink_heartbeat_message, 0, 2, 12, 0, status, version)
        assert got == want, (version, status)


def test_a_port_that_cannot_listen_says_why_and_a_port_without_client_has_no_descriptor():
    with pytest.raises(ConfigError) as err:
        pb._TcpPort("192.0.2.1", 4560)  # TEST-NET-1: not an address of this machine
    assert str(err.value) == "px4 bridge cannot listen on 192.0.2.1:4560: Cannot assign requested address."
    port = pb._TcpPort("127.0.0.1", 0)
    try:
        assert port.conn is None and port.fileno() == -1 and port.address == "tcp:127.0.0.1:0"
    finally:
        port.close()


def test_every_read_the_parser_chokes_on_counts_as_malformed():
    v = px4_vehicle([b"\xfd\x01junk", b"\xfd\x02junk", b"\xfd\x03junk"])

    def choke(data):
        raise ValueError("corrupt frame")

    v.parser.parse_buffer = choke
    for k in (1, 2, 3):
        v.read(sent_us=0)
        assert v.stats.malformed == k and v.stats.disconnects == 0


def test_status_lines_one_per_vehicle():
    from types import SimpleNamespace

    def stats(late, unanswered, malformed, connects):
        return SimpleNamespace(late_steps=late, unanswered_steps=unanswered, malformed=malformed, connects=connects)

    vehicles = [
        SimpleNamespace(index=0, port=SimpleNamespace(address="tcp:127.0.0.1:4560"), connected=True, armed=True,
                        stats=stats(3, 1, 2, 2)),
        SimpleNamespace(index=1, port=SimpleNamespace(address="tcp:127.0.0.1:4561"), connected=True, armed=False,
                        stats=stats(0, 0, 0, 1)),
        SimpleNamespace(index=2, port=SimpleNamespace(address="tcp:127.0.0.1:4562"), connected=False, armed=False,
                        stats=stats(0, 4, 0, 0)),
    ]
    truth = SimpleNamespace(position=np.array([[1.0, -2.0, 0.5], [0.0, 0.25, 1.0], [-3.456, 0.0, 0.0]]))
    bridge = SimpleNamespace(vehicles=vehicles, sim=SimpleNamespace(truth=lambda: truth, time=1.5))
    assert pb.Px4Bridge.status_lines(bridge) == [
        "px4[0] tcp:127.0.0.1:4560 t=   1.50s armed    pos ENU (+1.00, -2.00, +0.50) m late=3 unanswered=1 "
        "malformed=2 reconnects=1",
        "px4[1] tcp:127.0.0.1:4561 t=   1.50s disarmed pos ENU (+0.00, +0.25, +1.00) m late=0 unanswered=0 "
        "malformed=0 reconnects=0",
        "px4[2] tcp:127.0.0.1:4562 t=   1.50s waiting  pos ENU (-3.46, +0.00, +0.00) m late=0 unanswered=4 "
        "malformed=0 reconnects=0",
    ]


def test_ardupilot_status_lines_one_per_vehicle():
    from types import SimpleNamespace

    from viper_sim.mavlink.ardupilot_bridge import ArduPilotBridge

    def stats(late, missed, repeated, resets, malformed):
        return SimpleNamespace(late_steps=late, missed_frames=missed, repeated_frames=repeated, resets=resets,
                               malformed=malformed)

    vehicles = [
        SimpleNamespace(index=0, address="udp:127.0.0.1:9002", peer=("127.0.0.1", 50000),
                        thrusts=np.array([0.0, 0.5, 0.0, 0.0]), stats=stats(1, 2, 3, 4, 5)),
        SimpleNamespace(index=1, address="udp:127.0.0.1:9012", peer=None, thrusts=np.zeros(4),
                        stats=stats(0, 0, 0, 0, 0)),
    ]
    truth = SimpleNamespace(position=np.array([[1.0, -2.0, 0.5], [0.125, 3.0, -0.004]]))
    bridge = SimpleNamespace(vehicles=vehicles, sim=SimpleNamespace(truth=lambda: truth), frame_time=12.5)
    assert ArduPilotBridge.status_lines(bridge) == [
        "ardupilot[0] udp:127.0.0.1:9002 t=  12.50s connected armed pos ENU (+1.00, -2.00, +0.50) m late=1 missed=2 "
        "repeated=3 resets=4 malformed=5",
        "ardupilot[1] udp:127.0.0.1:9012 t=  12.50s waiting idle pos ENU (+0.12, +3.00, -0.00) m late=0 missed=0 "
        "repeated=0 resets=0 malformed=0",
    ]


class PollingBridge:
    """What ArduPilotBridge.run drives: each poll moves frame time on by 1/64 s and the wall clock by 1/4 s."""

    def __init__(self):
        self.frame_time, self.wall, self.polls, self.statuses = 0.0, 0.0, 0, []

    def clock(self):
        return self.wall

    def poll(self, timeout_s):
        assert timeout_s == 0.05
        self.polls += 1
        if self.polls > 100:
            raise RuntimeError("run did not stop")
        self.frame_time += 1 / 64
        self.wall += 0.25

    def status_lines(self):
        return [f"at {self.wall}"]


def test_ardupilot_run_answers_for_its_frame_time_and_reports_on_its_wall_clock():
    import threading

    from viper_sim.mavlink.ardupilot_bridge import ArduPilotBridge

    b = PollingBridge()
    ArduPilotBridge.run(b, 0.125, status_every_s=1.0, on_status=b.statuses.append)
    # 0.125 s of frame time is 8 polls of 1/64 s; the wall clock passes 1.0 and 2.0 (each reached exactly)
    assert b.polls == 8 and b.frame_time == 0.125
    assert b.statuses == [["at 1.0"], ["at 2.0"]]
    b = PollingBridge()
    ArduPilotBridge.run(b, 0.125)  # no status wanted: none is asked for
    assert b.polls == 8
    b = PollingBridge()
    ArduPilotBridge.run(b, 0.125, status_every_s=0.0, on_status=b.statuses.append)
    assert b.statuses == []
    stop = threading.Event()
    b = PollingBridge()

    def poll_and_stop(timeout_s, _poll=b.poll):
        _poll(timeout_s)
        if b.polls == 3:
            stop.set()

    b.poll = poll_and_stop
    ArduPilotBridge.run(b, None, stop=stop)
    assert b.polls == 3


# --- sixth session (issue 27 mutation survivors, second pass) ---------------------------------------------------------
class SerialLink:
    """What link.open_link gives for a serial device, recorded: its writes, reads and closing."""

    def __init__(self, fd=7, reads=()):
        if fd is not None:
            self.fd = fd
        self.reads, self.written, self.asked, self.closed = list(reads), [], [], False

    def write(self, data):
        self.written.append(bytes(data))

    def recv(self, n):
        self.asked.append(n)
        return self.reads.pop(0) if self.reads else b""

    def close(self):
        self.closed = True


def serial_port(monkeypatch, link):
    opened = []

    def open_link(conn, **kw):
        opened.append((conn, kw))
        return link

    monkeypatch.setattr(pb, "open_link", open_link)
    return opened


def test_the_serial_port_opens_its_device_as_the_simulator_and_reads_and_writes_through_it(monkeypatch):
    pytest.importorskip("serial")                      # pyserial (the dev extra): the serial port needs it
    link = SerialLink(fd=7, reads=[b"\xfd\x01", b""])
    opened = serial_port(monkeypatch, link)
    port = pb._SerialPort("serial:/dev/ttyACM0:921600", 3, 51)
    assert opened == [("serial:/dev/ttyACM0:921600", dict(source_system=3, source_component=51))]
    assert port.conn is link and port.address == "serial:/dev/ttyACM0:921600" and port.fileno() == 7
    assert port.accept() is False                      # nothing to accept on a serial line
    assert port.send(b"abc") == 3 and link.written == [b"abc"]
    assert port.recv() == b"\xfd\x01"
    assert port.recv() is pb._NO_DATA                  # nothing waiting is not a hang-up
    assert link.asked == [4096, 4096]
    port.drop()
    assert port.conn is link                           # a serial line is never dropped
    port.close()
    assert link.closed
    assert pb._SerialPort("serial:/dev/ttyACM0:921600", 1, 1).fileno() == 7
    serial_port(monkeypatch, SerialLink(fd=None))
    assert pb._SerialPort("serial:/dev/ttyACM0:921600", 1, 1).fileno() == -1   # no descriptor
    none_fd = SerialLink(fd=7)
    none_fd.fd = None
    serial_port(monkeypatch, none_fd)
    assert pb._SerialPort("serial:/dev/ttyACM0:921600", 1, 1).fileno() == -1


def test_a_serial_bridge_opens_one_port_with_its_ids_and_checks_the_sensor_rate(monkeypatch):
    from types import SimpleNamespace

    pytest.importorskip("serial")

    from viper_sim.mavlink.hil_sensors import HilSensorConfig

    opened = serial_port(monkeypatch, SerialLink())
    monkeypatch.setattr(pb, "HilSensors", lambda sim, i, home, cfg: ("sensors", i))
    sim = SimpleNamespace(dt=0.002, n=1, airframe="x500")
    cfg = Px4BridgeConfig(serial="serial:/dev/ttyACM0:921600", lockstep=False, system_id=3, component_id=42)
    bridge = pb.Px4Bridge(sim, cfg)
    assert opened == [("serial:/dev/ttyACM0:921600", dict(source_system=3, source_component=42))]
    assert bridge.physics_per_step == 2 and bridge.dt == 1 / 250 and len(bridge.vehicles) == 1
    # whole physics steps: 250 Hz = 2 steps of 2 ms; 500 Hz = 1 step; 249.9999 Hz is 2 steps to within 4e-7
    for rate, steps in ((500.0, 1), (249.9999, 2)):
        assert pb.Px4Bridge(sim, cfg, HilSensorConfig(sensor_rate_hz=rate)).physics_per_step == steps
    for rate in (249.99, 300.0, 1000.0):               # 4e-5 off, 1.67 steps, half a step
        with pytest.raises(ConfigError) as err:
            pb.Px4Bridge(sim, cfg, HilSensorConfig(sensor_rate_hz=rate))
        assert str(err.value) == f"sensor_rate_hz {rate:g} must divide the physics rate 500 Hz into whole steps."


def test_the_slow_crc_is_crc16_mcrf4xx(monkeypatch):
    # the published check value of CRC-16/MCRF4XX (MAVLink's X.25): "123456789" from 0xFFFF gives 0x6F91
    assert pb._crc_function()(b"123456789", 0xFFFF) == 0x6F91
    from types import SimpleNamespace

    monkeypatch.setattr(pb, "mavlink", SimpleNamespace(x25crc=mavlink.x25crc))   # a pymavlink without mcrf4xx
    slow = pb._crc_function()
    assert slow is not mavlink.mcrf4xx
    assert slow(b"123456789", 0xFFFF) == 0x6F91
    assert slow(b"56789", slow(b"1234", 0xFFFF)) == 0x6F91   # carried on from a running value
    assert slow(b"", 0x1234) == 0x1234


def test_a_tcp_client_is_taken_non_blocking_without_nagle_and_replaces_the_last():
    port = pb._TcpPort("127.0.0.1", 0)
    addr = port.server.getsockname()
    clients = []
    try:
        assert port.accept() is False                  # nobody waiting
        for _ in range(2):
            c = socket.create_connection(addr)
            clients.append(c)
            for _ in range(200):
                if port.accept():
                    break
                time.sleep(0.005)
            conn = port.conn
            assert conn is not None and conn.getblocking() is False
            assert conn.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) != 0
            assert port.fileno() == conn.fileno() >= 0
            with pytest.raises(BlockingIOError):
                port.recv()                            # nothing sent yet: a non-blocking read says so
        clients[1].sendall(b"hi")
        for _ in range(200):
            try:
                assert port.recv() == b"hi"            # the second client's
                break
            except BlockingIOError:
                time.sleep(0.005)
        else:
            raise AssertionError("no data")
        port.drop()
        assert port.conn is None and port.fileno() == -1
    finally:
        for c in clients:
            c.close()
        port.close()


class PartialPort:
    """A port whose socket takes only ``take`` bytes of each send."""

    def __init__(self, take):
        self.take, self.conn, self.sent, self.dropped = take, object(), [], 0

    def send(self, data):
        self.sent.append(bytes(data))
        return min(self.take, len(data))

    def drop(self):
        self.dropped += 1
        self.conn = None


def test_what_a_slow_peer_did_not_take_goes_first_next_time_and_too_much_of_it_disconnects():
    v = Px4Vehicle(0, PartialPort(3), motor_map("x500", "px4"), None, 1, 51)
    v.send(b"abcdef", max_backlog=10)
    assert v.backlog == b"def"
    v.send(b"ghi", max_backlog=10)
    assert v.port.sent == [b"abcdef", b"defghi"] and v.backlog == b"ghi"
    v.send(b"0123456789", max_backlog=10)              # 13 bytes, 3 taken: 10 left, not more than 10
    assert v.backlog == b"0123456789"
    assert v.stats.backlog_drops == 0 and v.port.dropped == 0
    v.send(b"x", max_backlog=10)                       # 11 bytes, 3 taken: 8 left
    assert v.backlog == b"3456789x"
    v.send(b"yyyyyy", max_backlog=10)                  # 14, 3 taken: 11 left, more than 10: disconnected
    assert v.stats.backlog_drops == 1 and v.port.dropped == 1 and v.backlog == b""
    n = len(v.port.sent)
    v.send(b"z", max_backlog=10)                       # not connected: nothing sent
    assert len(v.port.sent) == n


def test_status_reports_come_every_status_period_of_the_wall_clock():
    from types import SimpleNamespace

    clock = [100.0]
    sim = SimpleNamespace(time=0.0)

    def step():                                        # one step: 0.25 s of simulation and of the wall clock
        sim.time += 0.25
        clock[0] += 0.25

    bridge = SimpleNamespace(sim=sim, dt=0.25, clock=lambda: clock[0], step=step,
                             status_lines=lambda: [f"t={sim.time:g}"])
    reports = []
    pb.Px4Bridge.run(bridge, 3.0, status_every_s=1.0, on_status=lambda lines: reports.append((clock[0], lines)))
    assert sim.time == 3.0                             # 12 steps
    assert reports == [(101.0, ["t=1"]), (102.0, ["t=2"]), (103.0, ["t=3"])]
    sim.time = 0.0
    reports.clear()
    pb.Px4Bridge.run(bridge, 1.0, status_every_s=0.0, on_status=lambda lines: reports.append(lines))
    assert sim.time == 1.0 and reports == []           # no period: no reports


def test_an_empty_payload_frame_decodes_as_pymavlink_decodes_it():
    # a 12-byte frame: header, no payload, checksum (senders never truncate the first byte; pymavlink still
    # parses it, zero-filled): the fast decoder and pymavlink's parser agree on it
    hdr = bytes([0xFD, 0, 0, 0, 0, 1, 1]) + bytes((93, 0, 0))            # HIL_ACTUATOR_CONTROLS is message 93
    crc = x25crc(hdr[1:])
    crc.accumulate(bytes([mavlink.MAVLink_hil_actuator_controls_message.crc_extra]))
    frame = hdr + struct.pack("<H", crc.crc)
    (msg,) = mavlink.MAVLink(None).parse_buffer(frame)
    assert decode_actuator_frame(frame) == (msg.time_usec, msg.flags, tuple(msg.controls), msg.mode) == (
        0, 0, (0.0,) * 16, 0)


class DatagramSocket:
    """A UDP socket stand-in handing out queued datagrams (or raising queued errors), then nothing."""

    def __init__(self, queue):
        self.queue = list(queue)

    def recvfrom(self, n):
        if not self.queue:
            raise BlockingIOError
        item = self.queue.pop(0)
        if isinstance(item, BaseException):
            raise item
        return item, ("127.0.0.1", 5760)

    def close(self):
        pass


def test_one_receive_reads_every_waiting_datagram_past_errors_and_garbage():
    v = ArduPilotVehicle(0, "127.0.0.1", 0, None, None)
    v.sock.close()
    v.sock = DatagramSocket([ConnectionRefusedError(111, "Connection refused"), b"garbage", servo16(1), servo16(2)])
    v.receive(now=5.0)
    # the ICMP error and the garbage are passed over; both frames read, the newer one pending (one missed)
    assert v.stats.malformed == 1 and v.last_frame == 2 and v.pending.frame_count == 2
    assert v.stats.missed_frames == 1 and v.peer == ("127.0.0.1", 5760) and v.last_packet_wall == 5.0


def test_an_ardupilot_bridge_without_home_or_sensor_config_takes_the_defaults(monkeypatch):
    from types import SimpleNamespace

    from mavlink_peers import free_udp_ports

    from viper_sim.mavlink import ardupilot_bridge as ab
    from viper_sim.mavlink.frames import GeodeticHome
    from viper_sim.mavlink.hil_sensors import HilSensorConfig

    made = []

    def sensors(sim, i, home, cfg):
        made.append((i, home, cfg))
        return SimpleNamespace(range_due=lambda t: False)

    monkeypatch.setattr(ab, "HilSensors", sensors)
    sim = SimpleNamespace(n=1, airframe="x500", time=0.0)
    with ab.ArduPilotBridge(sim, ArduPilotBridgeConfig(port_base=free_udp_ports(1))) as bridge:
        assert bridge.home == GeodeticHome() and made == [(0, GeodeticHome(), HilSensorConfig())]


def test_a_frame_that_moves_the_clock_less_than_half_a_physics_step_steps_nothing():
    from types import SimpleNamespace

    from viper_sim.mavlink import ardupilot_bridge as ab
    from viper_sim.mavlink.ardupilot_bridge import ServoPacket

    calls = []
    sim = SimpleNamespace(dt=0.002, time=0.0, set_thrusts=lambda t: calls.append("thrusts"),
                          step=lambda n: calls.append(("step", n)))
    sensors = SimpleNamespace(read_imu=lambda e: calls.append(("imu", e)), read_range=lambda: None,
                              ardupilot_frame=lambda t: {"timestamp": t})
    replies = []
    v = SimpleNamespace(index=0, reset_requested=False, pending=ServoPacket(1000, 1, (1000,) * 16),
                        motors=SimpleNamespace(thrusts_from_pwm=lambda pwm: np.zeros(4)),
                        stats=ab.ArduPilotStats(), sensors=sensors, reply=replies.append)
    bridge = SimpleNamespace(sim=sim, frame_time=0.0, _imu_time=0.0, vehicles=[v], _range_due=[lambda t: False],
                             _thrusts=np.zeros((1, 4)), steps=0)
    ab.ArduPilotBridge._step(bridge, [v])
    # 1 kHz frames: 1 ms of frame time, floor(0.001 / 0.002 + 0.5) = 1 physics step
    assert calls == ["thrusts", ("step", 1), ("imu", 0.0)]
    calls.clear()
    sim.time = 0.002                                   # the step done; the frame clock is at 1 ms
    v.pending = ServoPacket(4000, 2, (1000,) * 16)
    ab.ArduPilotBridge._step(bridge, [v])
    # 0.25 ms more: floor((0.00125 - 0.002) / 0.002 + 0.5) = 0 steps: no physics, no IMU read
    assert calls == ["thrusts"] and bridge.steps == 2 and len(replies) == 2 and v.pending is None


def test_a_reset_drone_is_back_at_its_start_at_rest_with_its_motors_off(monkeypatch):
    from types import SimpleNamespace

    from viper_sim.mavlink import ardupilot_bridge as ab

    monkeypatch.setattr(ab, "mujoco", SimpleNamespace(mj_forward=lambda model, data: None))
    data = SimpleNamespace(qpos=np.full(14, 9.0), qvel=np.full(12, 9.0), ctrl=np.full(8, 9.0), act=np.full(8, 9.0))
    scene = SimpleNamespace(qpos_adr=[0, 7], qvel_adr=[0, 6], starts=[(0.0, 0.0, 0.1), (1.0, 2.0, 0.05)],
                            actuator_ids=[np.arange(4), np.arange(4, 8)])
    sim = SimpleNamespace(scene=scene, data=data, model=SimpleNamespace(actuator_actadr=np.arange(8)),
                          crashed=np.array([True, True]))
    resets = []
    vehicles = [SimpleNamespace(thrusts=np.ones(4), sensors=SimpleNamespace(reset=lambda k=k: resets.append(k)))
                for k in range(2)]
    ab.ArduPilotBridge._reset_drone(SimpleNamespace(sim=sim, vehicles=vehicles), 1)
    assert data.qpos[7:].tolist() == [1.0, 2.0, 0.05, 1.0, 0.0, 0.0, 0.0] and data.qpos[:7].tolist() == [9.0] * 7
    assert data.qvel[6:].tolist() == [0.0] * 6 and data.qvel[:6].tolist() == [9.0] * 6
    assert data.ctrl[4:].tolist() == [0.0] * 4 and data.act[4:].tolist() == [0.0] * 4 and data.ctrl[0] == 9.0
    assert sim.crashed.tolist() == [True, False] and vehicles[1].thrusts.tolist() == [0.0] * 4 and resets == [1]


def test_a_lockstep_step_waits_for_each_engaged_vehicle_until_the_late_timeout_and_counts_who_answered(monkeypatch):
    from types import SimpleNamespace

    clock = [50.0]
    timeouts = []

    def vehicle(engaged, armed, answers):
        v = SimpleNamespace(connected=True, engaged=engaged, armed=armed, answered=False, reads=[],
                            stats=pb.VehicleStats())

        def read(t_us):
            v.reads.append(t_us)
            v.answered = answers
        v.read = read
        return v

    prompt, late, silent, booting = (vehicle(True, True, True), vehicle(True, True, False),
                                     vehicle(True, False, False), vehicle(False, False, False))

    def select(r, w, x, timeout):                      # the first wait: the prompt one answers at once; then nothing
        timeouts.append(timeout)
        assert len(timeouts) < 10, "the wait does not end"
        if prompt in r:
            return [prompt], [], []
        clock[0] += timeout                            # nothing until the timeout
        return [], [], []

    monkeypatch.setattr(pb, "select", SimpleNamespace(select=select))
    bridge = SimpleNamespace(vehicles=[prompt, late, silent, booting], clock=lambda: clock[0],
                             config=SimpleNamespace(late_timeout_s=0.25))
    pb.Px4Bridge._wait_for_answers(bridge, 4000)
    assert timeouts == [0.25, 0.25] and clock[0] == 50.25  # the deadline is the step's, not each read's
    assert prompt.reads == [4000] and booting.reads == []
    s = [(v.stats.answered_steps, v.stats.late_steps, v.stats.unanswered_steps, v.stats.not_waited_steps)
         for v in (prompt, late, silent, booting)]
    assert s == [(1, 0, 0, 0), (0, 1, 0, 0), (0, 0, 1, 0), (0, 0, 0, 1)]   # armed and silent: late; disarmed: not


def test_a_repeated_frame_does_not_end_the_read_of_the_datagrams_behind_it():
    v = ArduPilotVehicle(0, "127.0.0.1", 0, None, None)
    v.sock.close()
    v.sock = DatagramSocket([servo16(1)])
    v.receive(now=1.0)
    v.pending = None                                   # frame 1 stepped
    v.sock = DatagramSocket([servo16(1), servo16(2)])  # frame 1 again (its reply was lost), then frame 2
    v.receive(now=2.0)
    assert v.stats.repeated_frames == 1 and v.owed_repeats == 1
    assert v.pending is not None and v.pending.frame_count == 2 and v.last_frame == 2


def test_fields_go_in_mavlinks_wire_order_worked_out_afresh(monkeypatch):
    # MAVLink 2 puts a message's fields largest type first, in declaration order among equals: HEARTBEAT declares
    # type, autopilot, base_mode, custom_mode (uint32), system_status, mavlink_version; custom_mode goes first
    monkeypatch.setattr(pb, "_DECLARED_AT", {})       # nothing worked out yet
    hb = mavlink.MAVLink_heartbeat_message
    assert pb._wire_order(hb, ("t", "a", "b", "c", "s", "v")) == ["c", "t", "a", "b", "s", "v"]
    assert pb._DECLARED_AT[hb] == [3, 0, 1, 2, 4, 5]
    assert pb._wire_order(hb, ("t", "a", "b", "c", "s", "v")) == ["c", "t", "a", "b", "s", "v"]   # from the cache
    # arrays are flattened in place: HIL_ACTUATOR_CONTROLS is time_usec (uint64), controls (float[16]), mode, flags
    act = mavlink.MAVLink_hil_actuator_controls_message
    assert act.fieldnames == ["time_usec", "controls", "mode", "flags"]
    assert pb._wire_order(act, (1, [0.5] * 16, 2, 3)) == [1, 3] + [0.5] * 16 + [2]   # flags is a uint64 too


class CountingPort:
    def __init__(self, connected):
        self.conn = object() if connected else None
        self.accepts = 0

    def accept(self):
        self.accepts += 1
        return False


def test_a_connected_vehicle_looks_for_a_new_connection_every_50_steps_and_a_waiting_one_every_step():
    v = Px4Vehicle(0, CountingPort(connected=True), motor_map("x500", "px4"), None, 1, 51)
    asked = []
    for step in range(1, 102):
        before = v.port.accepts
        v.poll_accept()
        if v.port.accepts > before:
            asked.append(step)
    assert asked == [1, 51, 101]
    v = Px4Vehicle(0, CountingPort(connected=False), motor_map("x500", "px4"), None, 1, 51)
    for _ in range(5):
        v.poll_accept()
    assert v.port.accepts == 5


def test_a_serial_bridge_refuses_a_scene_of_several_drones(monkeypatch):
    from types import SimpleNamespace

    pytest.importorskip("serial")
    serial_port(monkeypatch, SerialLink())
    cfg = Px4BridgeConfig(serial="serial:/dev/ttyACM0:921600", lockstep=False)
    with pytest.raises(ConfigError) as err:
        pb.Px4Bridge(SimpleNamespace(dt=0.002, n=2, airframe="x500"), cfg)
    assert str(err.value) == "px4 bridge over serial flies one vehicle, the scene has 2."
