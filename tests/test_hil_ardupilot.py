"""ArduPilot JSON bridge over UDP against the scripted ArduPilot-like peer.

Ports 19002+ (not ArduPilot's 9002). The peer re-sends a frame when no reply came within its
timeout, as ArduPilot does, so nothing here can wait forever.
"""

import json

import numpy as np
import pytest
from hil_peers import ArduPilotPeer

from viper_sim.mavlink.ardupilot_bridge import ArduPilotBridge, ArduPilotBridgeConfig
from viper_sim.mavlink.hil_sensors import HilSensorConfig
from viper_sim.sim.multirotor import MultiDroneSim
from viper_sim.sim.scene import build_scene


def _bridge(port, n=1, timestep=0.002):
    sim = MultiDroneSim(build_scene(None, n, airframe="x500", timestep=timestep, start_spacing=1.2))
    return sim, ArduPilotBridge(sim, ArduPilotBridgeConfig(port_base=port, late_timeout_s=0.2), HilSensorConfig())


def _hover_target(sim, i=0, height=0.5):
    x, y, _ = sim.truth().position[i]
    return np.array([y, x, -height])


def _fly(bridge, peer, frames):
    """Bridge and peer take turns in this thread over the real UDP sockets (see test_hil_px4)."""
    peer.open()
    try:
        for _ in range(frames):
            expected = peer.send_frame()
            bridge.poll(1.0)  # returns once the packets are in; a repeated frame is answered in the same call
            for _ in range(expected):
                assert peer.take_reply(max_resends=0)
    finally:
        peer.close()


def test_hover_10s_then_follow_a_half_metre_step():
    # 100 frames/s (SIM_RATE_HZ 100, to keep the test short) against 2 ms physics: 5 physics steps a frame
    sim, bridge = _bridge(19002)
    hover = _hover_target(sim)
    step = hover + np.array([0.0, 0.5, 0.0])  # 0.5 m east
    peer = ArduPilotPeer(19002, lambda t: hover if t < 14.0 else step, frames=19 * 100, rate_hz=100)
    times, pos = [], []
    peer.open()
    try:
        for _ in range(peer.frames):
            peer.send_frame()
            assert bridge.poll(1.0)
            assert peer.take_reply(max_resends=0)
            times.append(bridge.frame_time)
            pos.append(sim.truth().position[0].copy())
    finally:
        peer.close()
        bridge.close()
    t, p = np.array(times), np.array(pos)
    start = p[0]
    stats = bridge.vehicles[0].stats
    assert stats.frames == 19 * 100 and stats.missed_frames == 0 and stats.late_steps == 0
    assert t[-1] == pytest.approx(19.0) and sim.time == pytest.approx(19.0)  # physics kept to frame time
    held = (t >= 3.9) & (t < 14.0)
    err = p[held] - np.array([start[0], start[1], 0.5])
    assert np.abs(err[:, 2]).max() < 0.05 and np.hypot(err[:, 0], err[:, 1]).max() < 0.05
    err = p[t >= 17.0] - np.array([start[0] + 0.5, start[1], 0.5])
    assert np.abs(err).max() < 0.05


def test_json_reply_fields_one_line_per_packet_to_the_sender():
    sim, bridge = _bridge(19003, timestep=1 / 1200)
    sim.step(600)  # rest on the floor
    peer = ArduPilotPeer(19003, _hover_target(sim), frames=50, rate_hz=1200, arm_at_s=100.0)
    _fly(bridge, peer, 50)
    bridge.close()
    assert len(peer.reply_lines) == 50 and bridge.vehicles[0].stats.replies == 50
    for line in peer.reply_lines:
        text = line.decode("ascii")
        assert text.startswith("\n{") and text.endswith("}\n") and text.count("\n") == 2  # one JSON line each
    r = json.loads(peer.reply_lines[-1])
    assert set(r) == {"timestamp", "imu", "position", "velocity", "quaternion", "rng_1"}
    assert r["timestamp"] == pytest.approx(50 / 1200, abs=1e-6)
    assert r["imu"]["accel_body"] == pytest.approx([0.0, 0.0, -9.81], abs=0.15)  # FRD at rest
    assert r["position"][2] == pytest.approx(-sim.truth().position[0, 2], abs=1e-3)  # NED down = -ENU up
    assert np.linalg.norm(r["quaternion"]) == pytest.approx(1.0)
    assert r["rng_1"] == -1.0  # on the floor the downward range is below the sensor's minimum


def test_repeated_missed_rewound_and_malformed_frames():
    sim, bridge = _bridge(19004)
    target = _hover_target(sim)
    peer = ArduPilotPeer(19004, target, frames=400, rate_hz=500, arm_at_s=0.0,
                         repeat_at=(100,), skip_at=(150,), garbage_at=(200,), rewind_at=(300,))
    _fly(bridge, peer, 400)
    bridge.close()
    s = bridge.vehicles[0].stats
    assert s.repeated_frames == 1  # same count twice: answered again, no physics step
    assert s.missed_frames == 5  # the count jumped by 5
    assert s.malformed == 3  # wrong magic, short packet, zero frame rate: dropped without reply
    assert s.resets == 1  # the count went back to 0: ArduPilot restarted
    assert s.frames == 400 and s.replies == 401 and len(peer.replies) == 401
    # the repeated frame's two replies are the same state; time moved one frame per new frame only
    assert peer.replies[100] == peer.replies[101]
    assert bridge.frame_time == pytest.approx(400 / 500)
    # after the reset the drone started again from the floor: it was back at its start
    ts = [r["timestamp"] for r in peer.replies]
    z_after = -peer.replies[302]["position"][2]
    assert z_after < 0.2 and ts[302] > ts[299]


def test_32_channel_packets_and_two_vehicles():
    import socket
    import struct

    sim, bridge = _bridge(19006, n=2)
    socks = []
    try:
        for i in range(2):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.settimeout(1.0)
            socks.append(s)
        for frame in range(3):
            socks[0].sendto(struct.pack("<HHI32H", 29569, 500, frame, *([1000] * 32)), ("127.0.0.1", 19006))
            socks[1].sendto(struct.pack("<HHI16H", 18458, 500, frame, *([1000] * 16)), ("127.0.0.1", 19016))
            for _ in range(20):
                if bridge.poll(0.05):
                    break
            for s in socks:
                json.loads(s.recvfrom(4096)[0])
        # only vehicle 0 talks now: the physics waits late_timeout_s for vehicle 1, then goes on
        socks[0].sendto(struct.pack("<HHI32H", 29569, 500, 3, *([1000] * 32)), ("127.0.0.1", 19006))
        stepped = False
        for _ in range(40):
            if bridge.poll(0.05):
                stepped = True
                break
        assert stepped
        json.loads(socks[0].recvfrom(4096)[0])
    finally:
        for s in socks:
            s.close()
        bridge.close()
    v0, v1 = bridge.vehicles
    assert v0.stats.frames == 4 and v1.stats.frames == 3 and v0.stats.malformed == 0
    assert v1.stats.late_steps == 1 and bridge.steps == 4
