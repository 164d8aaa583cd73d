"""Betaflight SITL in the loop: packets, configuration as code, frame conventions per axis checked
against the firmware itself, and lockstep flights of the whoop75 checked against their setpoints.
The flights run the firmware on its packet clock, so they repeat exactly (tests/test_betaflight_packet_clock.py)
and their bounds sit just above what they fly.

The firmware tests need the SITL binary that ``viper-sim firmware betaflight`` builds and caches
(CI builds it before pytest); without it they skip with that command as the reason.
"""

from __future__ import annotations

import math
import os
import socket
import struct
from pathlib import Path

import numpy as np
import pytest

import viper_sim  # noqa: F401  (headless MuJoCo default)
from viper_sim.errors import ConfigError
from viper_sim.mavlink.betaflight_bridge import (
    FDM,
    RC,
    SERVO,
    BetaflightBridge,
    BetaflightBridgeConfig,
    fdm_packet,
    free_instances,
    parse_servo_packet,
    rc_packet,
)
from viper_sim.mavlink.betaflight_build import apply_patches, ports
from viper_sim.mavlink.betaflight_config import configure_sitl, msp_request, parse_cli_file
from viper_sim.mavlink.betaflight_pilot import BetaflightPilot
from viper_sim.mavlink.hil_motors import motor_map
from viper_sim.mavlink.hil_sensors import quat_ned_frd
from viper_sim.sim.multirotor import MultiDroneSim
from viper_sim.sim.scene import build_scene
from viper_sim.sim.state import quat_to_matrix, yaw_of

ROOT = Path(__file__).resolve().parents[1]
MSP_STATUS, MSP_RAW_IMU, MSP_ATTITUDE = 101, 102, 108
# SITL instances per test process: two pytest runs at once (each probes, then binds seconds later) never meet
BASE = 300 + (os.getpid() % 200) * 20
# servo packet slots (hil_motors' quad X output order)
FR, BL, FL, BR = 0, 1, 2, 3


# ---------------------------------------------------------------------------- no firmware needed
def test_packet_layouts_match_the_sitl_structs():
    assert (FDM.size, RC.size, SERVO.size) == (144, 40, 16)
    pkt = fdm_packet(1.5, (0.1, 0.2, 0.3), (1.0, 2.0, -9.81), (1.0, 0.0, 0.0, 0.0), (4, 5, 6), (7, 8, 9), 101325.0)
    v = struct.unpack("<18d", pkt)
    assert v[0] == 1.5 and v[1:4] == (0.1, 0.2, 0.3)
    # the firmware negates the accelerometer and reads FLU axes: the packet holds -f_FLU = (-fx, fy_frd, fz_frd)
    assert v[4:7] == (-1.0, 2.0, -9.81)
    assert v[7:11] == (1.0, 0.0, 0.0, 0.0) and v[11:14] == (4, 5, 6) and v[14:17] == (7, 8, 9) and v[17] == 101325.0
    rc = struct.unpack("<d16H", rc_packet(2.0, [1500, 900.4, 2100, 1000, 70000]))
    assert rc[1:6] == (1500, 900, 2100, 1000, 65535) and rc[6:] == (1000,) * 11
    assert parse_servo_packet(SERVO.pack(0.1, 0.2, 0.3, 0.4)) == pytest.approx((0.1, 0.2, 0.3, 0.4))
    assert parse_servo_packet(b"\0" * 15) is None
    assert parse_servo_packet(SERVO.pack(float("nan"), 0, 0, 0)) is None


def test_whoop_motor_order_is_betaflight_quadx_props_in():
    m = motor_map("whoop75", "betaflight")
    # slots FR, BL, FL, BR drive M1 (front-right), M3 (back-left), M4 (front-left), M2 (back-right)
    assert m.order == (0, 2, 3, 1) and not m.spin_reversed
    assert motor_map("crazyflie2", "betaflight").spin_reversed  # its props turn the other way


def test_bridge_refuses_an_airframe_with_reversed_props():
    sim = MultiDroneSim(build_scene(None, 1, airframe="crazyflie2", timestep=0.001))
    with pytest.raises(ConfigError, match="opposite to Betaflight's QUADX"):
        BetaflightBridge(sim, BetaflightBridgeConfig(first_instance=free_instances(1, BASE + 15)))


def test_cli_file_lines_are_checked(tmp_path):
    lines = parse_cli_file(viper_sim.mavlink.betaflight_config.DEFAULT_CLI_FILE)
    keys = {(ln.verb, ln.key) for ln in lines}
    assert {("set", "pid_process_denom"), ("aux", "0"), ("aux", "1"), ("mixer", "mixer"),
            ("set", "motor_pwm_protocol"), ("set", "acc_trim_roll"), ("feature", "AIRMODE")} <= keys
    bad = tmp_path / "bad.cli"
    bad.write_text("# ok\nset small_angle = 25\nsave\n")
    with pytest.raises(ConfigError, match=r"bad.cli, line 3: 'save' is not one of"):
        parse_cli_file(bad)
    bad.write_text("aux 0 0 0 1700\n")
    with pytest.raises(ConfigError, match="line 1: expected 'aux INDEX BOX CHANNEL"):
        parse_cli_file(bad)


def test_patches_match_the_shipped_source_once(tmp_path):
    src = tmp_path / "fw"
    files = {"src/platform/SIMULATOR/target/SITL/target.h": "//#define SIMULATOR_GYROPID_SYNC\n",
             "src/main/fc/core.c": "FAST_CODE bool pidLoopReady(void) { return true; }\n"}  # not 4.6's text
    for rel, text in files.items():
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        (src / rel).write_text(text)
    with pytest.raises(ConfigError, match=r"patch 'lockstep': src/main/fc/core.c in this firmware source does not "
                                          r"contain the expected text once \(found 0 times\)"):
        apply_patches(src, ("lockstep",))


# ---------------------------------------------------------------------------- with the firmware
# The flights run the SITL on its packet clock: its time and every packet it takes are the bridge's, so a
# flight repeats bit for bit and needs no retry. Two tests still drive a SITL on its wall clock (the frame
# test asks MSP between packets, the refusal test only talks CLI): on a loaded 2-core machine such a
# test was seen to fail on timing and pass on the next try, so those two get two more tries.
WALL_CLOCK_TIMING = pytest.mark.flaky(reruns=2)



@pytest.fixture
def sitl(sitl_build, tmp_path):
    inst = free_instances(1, BASE)
    proc = configure_sitl(sitl_build, inst, tmp_path / "sitl")
    assert proc.packet_clock  # the build of betaflight_build.DEFAULT_PATCHES has it
    yield proc
    proc.stop()


@pytest.fixture
def sitl_wall_clock(sitl_build, tmp_path):
    """A SITL on its wall clock: it keeps running (and answering MSP) while no state packet comes."""
    inst = free_instances(1, BASE + 2)
    proc = configure_sitl(sitl_build, inst, tmp_path / "sitl", packet_clock=False)
    yield proc
    proc.stop()


@WALL_CLOCK_TIMING
def test_configuration_that_reads_back_differently_is_refused(sitl_build, tmp_path):
    inst = free_instances(1, BASE + 10)

    def tamper(cli):
        cli.command("set angle_limit = 45")

    with pytest.raises(ConfigError, match=r"holds set angle_limit = 45 but .*betaflight_whoop.cli line \d+ says 30; "
                                          r"refusing to fly"):
        configure_sitl(sitl_build, inst, tmp_path / "sitl", tamper=tamper)


class PacketRig:
    """Drives a SITL with hand-made state packets (no physics): the firmware's answer per axis."""

    def __init__(self, proc):
        self.ports = p = proc.ports
        self.rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rx.bind(("127.0.0.1", p["pwm"]))
        self.rx.settimeout(0.05)
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.t = 0.0

    def run(self, n, channels, gyro_flu=(0.0, 0.0, 0.0), roll=0.0, pitch=0.0):
        """n state packets (1 ms apart) of a drone at this attitude (FLU angles) turning at ``gyro_flu``."""
        q = _quat_flu(roll, pitch)
        f_flu = quat_to_matrix(q[None])[0].T @ np.array([0.0, 0.0, 9.81])  # specific force at rest, body
        out = None
        for k in range(n):
            if k % 10 == 0:
                self.tx.sendto(rc_packet(self.t, channels), ("127.0.0.1", self.ports["rc"]))
            g = gyro_flu
            self.tx.sendto(fdm_packet(self.t, (g[0], -g[1], -g[2]), (f_flu[0], -f_flu[1], -f_flu[2]),
                                      quat_ned_frd(q), (0, 0, 0), (0, 0, 0), 101325.0),
                           ("127.0.0.1", self.ports["state"]))
            try:
                out = parse_servo_packet(self.rx.recv(64)) or out
            except socket.timeout:
                pass
            self.t += 0.001
        return np.array(out)

    def msp(self, command, fmt):
        return struct.unpack(fmt, msp_request(self.ports["cli"], command)[:struct.calcsize(fmt)])

    def close(self):
        self.rx.close()
        self.tx.close()


def _quat_flu(roll=0.0, pitch=0.0, yaw=0.0):
    """FLU -> ENU quaternion (w, x, y, z) from roll about x, pitch about y, yaw about z (ZYX)."""
    cr, sr, cp, sp = math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


@WALL_CLOCK_TIMING
def test_frame_conventions_per_axis_against_the_firmware(sitl_wall_clock):
    """Each state field's frame, checked by what the firmware reads (MSP) and how its PID loop answers."""
    rig = PacketRig(sitl_wall_clock)
    try:
        disarmed = (1500, 1500, 1000, 1500, 1000, 1800)
        assert rig.run(3000, disarmed).tolist() == [0.0, 0.0, 0.0, 0.0]  # boot, gyro calibration: motors off
        # level: Betaflight reads heading 90 deg (body x east in ENU = clockwise 90 from north), 1 g up
        assert rig.msp(MSP_ATTITUDE, "<3h") == (0, 0, 90)
        assert rig.msp(MSP_RAW_IMU, "<3h")[2] == 256
        armed_low = (1500, 1500, 1000, 1500, 1800, 1800)
        idle = rig.run(500, armed_low)
        assert idle == pytest.approx([0.055] * 4, abs=1e-6), "armed through AUX1: motors at motor_idle"
        hover = (1500, 1500, 1400, 1500, 1800, 1800)
        base = rig.run(300, hover)
        assert base == pytest.approx([base[0]] * 4, abs=1e-3) and base[0] > 0.3

        def answer(**kw):
            rig.run(200, hover)  # settle level first
            return rig.run(30, hover, **kw)

        # gyro, FRD in the packet: a right roll rate is read as +x and opposed by the right motors
        o = answer(gyro_flu=(1.0, 0.0, 0.0))
        assert o[FR] + o[BR] > o[FL] + o[BL] + 0.2
        o = answer(gyro_flu=(0.0, 1.0, 0.0))  # nose-down rate: front motors push back
        assert o[FR] + o[FL] > o[BR] + o[BL] + 0.2
        o = answer(gyro_flu=(0.0, 0.0, 1.0))  # counter-clockwise yaw rate: the counter-clockwise props speed up
        assert o[FR] + o[BL] > o[FL] + o[BR] + 0.2
        # quaternion FRD -> NED: rolled right reads roll +10 deg and levels with the right motors
        o = answer(roll=math.radians(10))
        assert rig.msp(MSP_ATTITUDE, "<3h")[0] == pytest.approx(100, abs=2)
        assert rig.msp(MSP_RAW_IMU, "<3h")[1] > 30  # accelerometer: the up vector leans to body +y (left)
        assert o[FR] + o[BR] > o[FL] + o[BL] + 0.2
        o = answer(pitch=math.radians(10))  # nose down
        assert rig.msp(MSP_ATTITUDE, "<3h")[1] == pytest.approx(100, abs=2)
        assert rig.msp(MSP_RAW_IMU, "<3h")[0] < -30
        assert o[FR] + o[FL] > o[BR] + o[BL] + 0.2
        # sticks in ANGLE mode: roll right, pitch forward, yaw right (clockwise)
        rig.run(200, hover)
        o = rig.run(30, (1600, 1500, 1400, 1500, 1800, 1800))
        assert o[FL] + o[BL] > o[FR] + o[BR]
        rig.run(200, hover)
        o = rig.run(30, (1500, 1600, 1400, 1500, 1800, 1800))
        assert o[BL] + o[BR] > o[FR] + o[FL]
        rig.run(200, hover)
        o = rig.run(30, (1500, 1500, 1400, 1600, 1800, 1800))
        assert o[FR] + o[BL] > o[FL] + o[BR] + 0.2  # counter-clockwise props push the body clockwise
    finally:
        rig.close()


def _flight(sitl, gyro_sign=(1.0, 1.0, 1.0)):
    sim = MultiDroneSim(build_scene(None, 1, airframe="whoop75", timestep=0.001))
    inst = int((sitl.ports["state"] - 9003) // 10)
    bridge = BetaflightBridge(sim, BetaflightBridgeConfig(first_instance=inst, late_timeout_s=0.5,
                                                          strict_lockstep=sitl.packet_clock))
    bridge.gyro_sign = gyro_sign
    return sim, bridge, BetaflightPilot(bridge)


def _track(pilot, record):
    def on_step(br):
        s = br.sim.truth_view()
        sp = pilot._sp
        record.append((br.sim.time, *s.position[0], *sp.position[0], float(yaw_of(s.quaternion[:1])[0])))
    return on_step


def test_hover_square_yaw_and_land_in_lockstep(sitl):
    sim, bridge, pilot = _flight(sitl)
    with bridge:
        pilot.arm()
        assert bridge.vehicles[0].stats.motor_packets > 0.95 * bridge.vehicles[0].stats.state_packets
        pilot.take_off()
        assert pilot.run_until(lambda: pilot.done[0], 10.0)
        rec: list = []
        pilot.run_until(lambda: False, 2.0)  # settle
        pilot.run_until(lambda: False, 10.0, _track(pilot, rec))
        h = np.array(rec)
        assert h[-1, 0] - h[0, 0] >= 9.99
        err = np.linalg.norm(h[:, 1:4] - np.array([0.0, 0.0, 0.5]), axis=1)
        # the issue asks 5 cm; on the packet clock it flies 2.1 mm
        assert err.max() < 0.01, f"hover error up to {err.max():.4f} m"
        # a 1 m square at 0.5 m, back to the start
        corners = np.array([[1.0, 0.0, 0.5], [1.0, 1.0, 0.5], [0.0, 1.0, 0.5], [0.0, 0.0, 0.5]])
        pilot.fly([corners])
        rec = []
        assert pilot.run_until(lambda: pilot.done[0], 30.0, _track(pilot, rec))
        h = np.array(rec)
        track = np.linalg.norm(h[:, 1:4] - h[:, 4:7], axis=1)
        # on the packet clock every run flies the same: up to 0.066 m behind or beside the moving setpoint
        # (a corner's braking), rms 0.043 m (on the wall clock runs differed, peaks 0.05-0.27 m); the
        # corners themselves are reached within the 5 cm acceptance radius
        assert track.max() < 0.08 and np.sqrt(np.mean(track ** 2)) < 0.05, \
            f"square: truth up to {track.max():.4f} m (rms {np.sqrt(np.mean(track ** 2)):.4f}) from the setpoint"
        for c in corners:  # every corner reached
            assert np.linalg.norm(h[:, 1:4] - c, axis=1).min() < 0.05
        assert np.linalg.norm(sim.truth().position[0] - corners[-1]) < 0.05
        # a yaw command (90 deg counter-clockwise, ENU) turns the drone that way, and back
        pilot.fly([corners[-1:]], yaw=math.pi / 2)
        pilot.run_until(lambda: False, 3.0)
        assert float(yaw_of(sim.truth().quaternion[:1])[0]) == pytest.approx(math.pi / 2, abs=math.radians(1))
        pilot.fly([corners[-1:]], yaw=0.0)
        pilot.run_until(lambda: False, 3.0)
        assert float(yaw_of(sim.truth().quaternion[:1])[0]) == pytest.approx(0.0, abs=math.radians(1))
        assert np.linalg.norm(sim.truth().position[0] - corners[-1]) < 0.05
        pilot.land()
        assert pilot.run_until(lambda: pilot.phase[0] == "landed", 10.0)
        pilot.run_until(lambda: False, 0.5)
        assert sim.truth().position[0, 2] < 0.02 and max(bridge.vehicles[0].outputs) == 0.0  # down and disarmed
        st = bridge.vehicles[0].stats
        # on the packet clock every state packet gets its motor packet (strict lockstep waits for each;
        # how late one comes is the machine's load, not asserted)
        assert st.motor_packets == st.state_packets and not sim.crashed[0]


def test_a_wrong_way_gyro_roll_axis_makes_the_hover_fail(sitl):
    """The same flight with the gyro's roll sign flipped in the bridge: the frame test has teeth."""
    sim, bridge, pilot = _flight(sitl, gyro_sign=(-1.0, 1.0, 1.0))
    with bridge:
        pilot.arm()
        pilot.take_off()
        rec: list = []
        pilot.run_until(lambda: False, 5.0, _track(pilot, rec))
        h = np.array(rec)
        late = h[h[:, 0] > h[0, 0] + 2.0]  # past the climb
        err = np.linalg.norm(late[:, 1:4] - np.array([0.0, 0.0, 0.5]), axis=1)
        assert err.max() > 0.05, "a flipped roll rate should not hover"


def test_instances_get_their_own_ports():
    assert ports(0) == {"pwm_raw": 9001, "pwm": 9002, "state": 9003, "rc": 9004, "cli": 5761}
    assert ports(3) == {"pwm_raw": 9031, "pwm": 9032, "state": 9033, "rc": 9034, "cli": 5791}


def test_betaflight_mission_finishes_with_the_firmware_in_the_summary(sitl_build, tmp_path, monkeypatch):
    """missions/betaflight.yaml: two whoops, each on its own SITL, the recommended planner, to the end."""
    from viper_sim.mavlink import betaflight_run
    from viper_sim.missions import Mission

    monkeypatch.setattr(betaflight_run, "SEARCH_FROM", BASE + 4)

    result = Mission.from_file(ROOT / "missions" / "betaflight.yaml").run(out=tmp_path / "out")
    s = result.summary
    assert s["end"] == "success" and s["true_success"], s["end"]
    bf = s["betaflight"]
    assert bf["firmware"] == "Betaflight 4.6.0 SITL" and bf["sdist"] == "betaflight==0.0.6"
    assert bf["patches"] == list(sitl_build.info["patches"]) and bf["flags_hash"] == sitl_build.info["flags_hash"]
    assert bf["landing"]["ok"]
    assert "packet_clock" in bf["patches"] and "loopback_only" in bf["patches"]
    assert (tmp_path / "out" / "summary.json").is_file()


def test_a_missing_compiler_is_one_sentence_with_the_command(monkeypatch, tmp_path, capsys):
    import viper_sim.mavlink.betaflight_build as bb
    from viper_sim.cli import main

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))  # an empty cache: a build would be needed
    monkeypatch.setattr(bb.shutil, "which", lambda name: None)
    assert main(["firmware", "betaflight"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "needs make and a C compiler" in err
    assert "`viper-sim firmware betaflight` again" in err and "build-essential" in err
    assert bb.find_sitl() is None and "run `viper-sim firmware betaflight`" in bb.missing_reason()


def test_betaflight_on_the_flow_ekf_flies_a_decision_step(sitl_build, tmp_path, monkeypatch):
    """flight.fidelity betaflight+flow: the position controller above the firmware flies on each drone's
    flow/IMU/range EKF; the believed positions drift from the true ones, the firmware still lands them."""
    from viper_sim.mavlink import betaflight_run
    from viper_sim.missions import Mission

    monkeypatch.setattr(betaflight_run, "SEARCH_FROM", BASE + 7)
    m = Mission.from_file(ROOT / "missions" / "betaflight.yaml",
                          overrides={"flight.fidelity": "betaflight+flow", "limits.max_steps": 1})
    s = m.run(out=tmp_path / "out").summary
    assert s["steps"] == 1 and s["end"] in ("success", "steps"), s["end"]  # "steps": the step limit
    assert s["betaflight"]["landing"]["ok"]
    traj = np.genfromtxt(tmp_path / "out" / "trajectories.csv", delimiter=",", names=True)
    gap = np.hypot(traj["true_x"] - traj["believed_x"], traj["true_y"] - traj["believed_y"])
    assert 0.0 < gap[-1] < 1.0  # map metres: drift, but the odometry still holds
