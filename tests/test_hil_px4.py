"""PX4 bridge over TCP against the scripted PX4-like peer: lockstep flight, messages, faults.

Ports 4760+ (not PX4's 4560) so parallel runs of others do not collide. Every wait is bounded:
the bridge's late timeout, the peer's socket timeouts, and a simulated-time duration.
"""

import time

import numpy as np
import pytest
from hil_peers import Px4Peer

from viper_sim.mavlink.frames import GeodeticHome
from viper_sim.mavlink.hil_sensors import HilSensorConfig
from viper_sim.mavlink.px4_bridge import Px4Bridge, Px4BridgeConfig
from viper_sim.sim.multirotor import MultiDroneSim
from viper_sim.sim.scene import build_scene

HOME = GeodeticHome()
HOME_TUPLE = (HOME.lat_deg, HOME.lon_deg, HOME.alt_m)


def _bridge(port, late_timeout=1.0, rate=250.0, n=1, **sensor_kw):
    sim = MultiDroneSim(build_scene(None, n, airframe="x500", timestep=0.002, start_spacing=1.2))
    cfg = Px4BridgeConfig(port_base=port, late_timeout_s=late_timeout)
    return sim, Px4Bridge(sim, cfg, HilSensorConfig(sensor_rate_hz=rate, state_rate_hz=rate, **sensor_kw), HOME)


def _hover_target(sim, i=0, height=0.5):
    x, y, _ = sim.truth().position[i]
    return np.array([y, x, -height])  # NED from home = the ENU origin


def test_hover_10s_then_follow_a_half_metre_step_in_lockstep():
    # Bridge and peer take turns in this thread (over the real sockets): on a loaded 2-core machine a
    # thread hand-off per step costs milliseconds of scheduling; the other tests run the peer in a thread.
    # 100 Hz sensor steps keep this 19 s flight short; the message test checks the 250 Hz default.
    sim, bridge = _bridge(4761, rate=100.0)
    hover = _hover_target(sim)
    step = hover + np.array([0.0, 0.5, 0.0])  # 0.5 m east
    peer = Px4Peer(4761, HOME_TUPLE, lambda t: hover if t < 14.0 else step).open()
    times, pos = [], []
    try:
        while sim.time < 19.0 - 1e-9:
            bridge.begin_step()
            peer.serve_until_answered()
            bridge.end_step()
            times.append(sim.time)
            pos.append(sim.truth().position[0].copy())
    finally:
        peer.sock.close()
        bridge.close()
    t, p = np.array(times), np.array(pos)
    start = p[0]
    stats = bridge.vehicles[0].stats
    assert stats.late_steps == 0 and stats.unanswered_steps == 0 and stats.malformed == 0
    assert stats.answered_steps + stats.not_waited_steps == len(t)  # once answering, every step waited for it
    assert stats.not_waited_steps == 1  # the first step, before the peer's first answer
    held = (t >= 3.9) & (t < 14.0)  # 10 s of hover after a 4 s climb
    assert t[held][-1] - t[held][0] >= 10.0 - 0.005
    err = p[held] - np.array([start[0], start[1], 0.5])
    assert np.abs(err[:, 2]).max() < 0.05 and np.hypot(err[:, 0], err[:, 1]).max() < 0.05
    settled = t >= 17.0
    err = p[settled] - np.array([start[0] + 0.5, start[1], 0.5])
    assert np.abs(err).max() < 0.05
    assert p[t >= 14.0, 0].max() - start[0] < 0.5 * 1.2  # overshoot under 20 %


def test_sensor_messages_rates_and_fields():
    sim, bridge = _bridge(4762)
    peer = Px4Peer(4762, HOME_TUPLE, _hover_target(sim), arm_at_s=100.0).start()  # never arms: rests on the floor
    peer.keep = 1000
    try:
        sim.step(250)  # settle on the floor first
        bridge.run(1.0)
    finally:
        peer.stop()
        bridge.close()
    m = peer.messages

    def count(kind, lo=0.7, hi=1.5):  # messages stamped in 0.8 s of simulated time, after the peer connected
        stamps = [x.time_boot_ms * 1000 if kind == "DISTANCE_SENSOR" else x.time_usec for x in m[kind]]
        return sum(lo * 1e6 <= s_us < hi * 1e6 for s_us in stamps)

    assert count("HIL_SENSOR") == 200 and count("HIL_STATE_QUATERNION") == 200 and count("HIL_GPS") == 8
    assert count("HIL_OPTICAL_FLOW") == 80 and count("DISTANCE_SENSOR") == 32
    s = m["HIL_SENSOR"][-1]
    assert s.fields_updated == 7167 and s.id == 0
    assert s.zacc == pytest.approx(-9.81, abs=0.1) and abs(s.xacc) < 0.1 and abs(s.yacc) < 0.1
    dts = np.diff([x.time_usec for x in m["HIL_SENSOR"]])
    assert (dts == 4000).all()  # simulated time, 250 Hz
    g = m["HIL_GPS"][-1]
    assert g.fix_type == 3 and abs(g.lat - HOME.lat_deg * 1e7) < 100 and g.alt == pytest.approx(HOME.alt_m * 1000 + 60,
                                                                                                   abs=300)
    d = m["DISTANCE_SENSOR"][-1]
    assert d.orientation == 25 and d.signal_quality == 1  # on the floor: below the sensor's range
    q = m["HIL_STATE_QUATERNION"][-1].attitude_quaternion
    assert q == pytest.approx([2 ** -0.5, 0, 0, 2 ** -0.5], abs=1e-3)  # facing east
    stats = bridge.vehicles[0].stats
    assert stats.unanswered_steps == 0 and stats.late_steps == 0  # disarmed answers still came in time


def test_late_answers_are_counted_and_do_not_hang():
    sim, bridge = _bridge(4763, late_timeout=0.05)
    # answers 60 and 61 come 0.2 s late: the bridge goes on without them, on the last command
    peer = Px4Peer(4763, HOME_TUPLE, _hover_target(sim), arm_at_s=0.0, late={60: 0.2, 61: 0.2}).start()
    try:
        bridge.run(0.6)
    finally:
        peer.stop()
        bridge.close()
    stats = bridge.vehicles[0].stats
    # each 0.2 s sleep outlasts several 0.05 s timeouts: a few late steps each, then the peer catches up
    # (a loaded machine can add a few more: 50 ms is a tight timeout, chosen to keep the test short)
    assert 2 <= stats.late_steps <= 40
    assert stats.answered_steps + stats.late_steps + stats.unanswered_steps + stats.not_waited_steps == bridge.steps
    assert bridge.steps == 150 and stats.answered_steps >= 100


def test_disconnect_and_reconnect_without_hang():
    sim, bridge = _bridge(4764, late_timeout=0.2)
    peer = Px4Peer(4764, HOME_TUPLE, _hover_target(sim), arm_at_s=0.0, disconnect_at=50, reconnect_after_s=0.05).start()
    try:
        bridge.run(0.8)
        v = bridge.vehicles[0]
        assert v.connected and v.engaged and v.armed  # the new connection is lockstepped again
    finally:
        peer.stop()
        bridge.close()
    assert peer.reconnected and v.stats.connects == 2
    assert peer.answers >= 150  # answers resumed after the reconnect
    assert v.stats.late_steps <= 2


def test_malformed_packets_are_dropped_and_counted():
    sim, bridge = _bridge(4765)
    peer = Px4Peer(4765, HOME_TUPLE, _hover_target(sim), arm_at_s=0.0, garbage_at=(20, 40)).start()
    try:
        bridge.run(0.3)
    finally:
        peer.stop()
        bridge.close()
    stats = bridge.vehicles[0].stats
    assert stats.malformed >= 4  # two corrupted packets (bad CRC) and two runs of garbage bytes
    assert stats.late_steps == 0  # the real answers behind them still arrived and counted
    assert stats.answered_steps + stats.not_waited_steps == bridge.steps == 75


def test_no_autopilot_paces_in_real_time_and_two_vehicles():
    sim, bridge = _bridge(4766, n=2)
    peer = Px4Peer(4767, HOME_TUPLE, _hover_target(sim, 1), arm_at_s=0.0).start()  # only vehicle 1 has a PX4
    try:
        bridge.run(0.4)
    finally:
        peer.stop()
        bridge.close()
    v0, v1 = bridge.vehicles
    assert not v0.connected and v0.stats.connects == 0
    assert v1.stats.answered_steps >= 95 and v1.stats.late_steps == 0
    assert sim.truth().position[1, 2] > sim.truth().position[0, 2]  # vehicle 1 took off, vehicle 0 did not


def test_realtime_mode_paces_by_the_clock_and_never_waits():
    class FakeClock:  # sleeping advances fake time at once: the test takes no wall time for pacing
        t = 50.0

        def __call__(self):
            return self.t

        def sleep(self, s):
            self.t += s

    clock = FakeClock()
    sim = MultiDroneSim(build_scene(None, 1, airframe="x500", timestep=0.002))
    bridge = Px4Bridge(sim, Px4BridgeConfig(port_base=4768, lockstep=False),
                       HilSensorConfig(gps=False), HOME, clock=clock, sleep=clock.sleep)
    peer = Px4Peer(4768, HOME_TUPLE, _hover_target(sim), arm_at_s=0.0).start()
    peer.keep = 1000
    try:
        t0 = clock.t
        bridge.run(0.4)
        deadline = time.monotonic() + 5.0
        while bridge.vehicles[0].stats.actuator_msgs < 5 and time.monotonic() < deadline:
            bridge.step()  # the peer's thread may need a moment of wall time to connect
            time.sleep(0.001)
        sim_elapsed, clock_elapsed = sim.time, clock.t - t0
    finally:
        peer.stop()
        bridge.close()
    stats = bridge.vehicles[0].stats
    # 250 Hz pacing: the fake clock moved one period per step (the first step starts the schedule)
    assert clock_elapsed == pytest.approx(sim_elapsed - 0.004, abs=1e-9) and bridge.steps >= 100
    assert stats.not_waited_steps == bridge.steps and stats.late_steps == 0  # real time: nothing is waited for
    assert stats.actuator_msgs >= 5  # answers were taken as they came
    assert "HIL_GPS" not in peer.messages and len(peer.messages["HIL_SENSOR"]) > 0  # GPS off: indoor flight
