"""Betaflight SITL's build patches that are about trust, not flight: the firmware listens on 127.0.0.1
only, and on its packet clock two runs of the same flight are the same run, bit for bit.

The firmware tests need the SITL binary that ``viper-sim firmware betaflight`` builds and caches; without
it they skip with that command as the reason.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

import viper_sim  # noqa: F401  (headless MuJoCo default)
from viper_sim.errors import ConfigError
from viper_sim.mavlink.betaflight_bridge import BetaflightBridgeConfig, SitlProcess, free_instances
from viper_sim.mavlink.betaflight_build import SitlBuild, ports
from viper_sim.mavlink.betaflight_run import betaflight_fleet
from viper_sim.sim.multirotor import MultiDroneSim
from viper_sim.sim.scene import build_scene

# SITL instances per test process (test_hil_betaflight.py uses 300 + ..., 20 apart): never the same ports
BASE = 4300 + (os.getpid() % 30) * 20



# ---------------------------------------------------------------------------- no firmware needed
def test_packet_clock_needs_a_build_with_the_patch_and_loopback(tmp_path):
    old = SitlBuild(tmp_path / "betaflight_SITL", {"patches": ["lockstep", "attitude_from_packet", "port_offset"]})
    with pytest.raises(ConfigError, match=r"built without the packet_clock patch; rebuild it with "
                                          r"`viper-sim firmware betaflight --force`"):
        SitlProcess(old, 0, tmp_path / "w", packet_clock=True)
    with pytest.raises(ConfigError, match=r"host must be a loopback address \(127.x.x.x\), got '192.168.1.5'"):
        BetaflightBridgeConfig(host="192.168.1.5")
    with pytest.raises(ConfigError, match="first_answer_timeout_s must be in"):
        BetaflightBridgeConfig(first_answer_timeout_s=0)


def test_the_packet_clock_patch_needs_the_lockstep_one(tmp_path, monkeypatch):
    from viper_sim.mavlink.betaflight_build import build_sitl

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    with pytest.raises(ConfigError, match="'packet_clock' needs 'lockstep'"):
        build_sitl(patches=("attitude_from_packet", "port_offset", "packet_clock"))


# ---------------------------------------------------------------------------- with the firmware
def _sockets_of(pid: int) -> list[tuple[str, str, int]]:
    """(kind, local address, local port) of every IPv4/IPv6 socket process ``pid`` holds (from /proc)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[len("socket:["):-1])
    found = []
    for kind in ("udp", "tcp", "udp6", "tcp6"):
        table = Path(f"/proc/net/{kind}")
        if not table.is_file():
            continue
        for line in table.read_text().splitlines()[1:]:
            f = line.split()
            if f[9] in inodes:
                addr, port = f[1].split(":")
                if len(addr) == 8:  # IPv4, little-endian hex
                    addr = ".".join(str(int(addr[i:i + 2], 16)) for i in (6, 4, 2, 0))
                found.append((kind, addr, int(port, 16)))
    return found


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads the socket tables in /proc/net")
@pytest.mark.parametrize("packet_clock", [False, True], ids=["wall-clock", "packet-clock"])
def test_the_sitl_listens_on_127_0_0_1_only(sitl_build, tmp_path, packet_clock):
    inst = free_instances(1, BASE + (1 if packet_clock else 0))
    proc = SitlProcess(sitl_build, inst, tmp_path / "sitl", packet_clock=packet_clock)
    try:
        proc.wait_ready()
        socks = _sockets_of(proc.proc.pid)  # stdbuf execs the firmware in place: the same process
    finally:
        proc.stop()
    p = ports(inst)
    kinds = {(kind, port) for kind, _, port in socks}
    # its two UDP servers (state, RC), its CLI/MSP TCP port and its two UDP senders (motors, raw PWM)
    assert {("udp", p["state"]), ("udp", p["rc"]), ("tcp", p["cli"])} <= kinds and len(socks) == 5, socks
    assert all(kind in ("udp", "tcp") and addr == "127.0.0.1" for kind, addr, _ in socks), socks


def _hover(first_instance: int):
    """Boot, arm, take off to 0.5 m and hover 2 s: every motor packet and the truth after every step."""
    sim = MultiDroneSim(build_scene(None, 1, airframe="whoop75", timestep=0.001))
    motors, truth = [], []
    with betaflight_fleet(sim, first_instance=first_instance) as (bridge, pilot, procs, _):
        assert procs[0].packet_clock

        def record(br):
            motors.append(br.vehicles[0].outputs)
            truth.append(np.r_[br.sim.truth_view().position[0], br.sim.truth_view().quaternion[0]])

        pilot.arm()
        pilot.take_off()
        pilot.run_until(lambda: False, 2.0, record)
        stats = bridge.vehicles[0].stats
    return np.array(motors), np.array(truth), stats


def test_two_identical_hovers_give_identical_motor_packets(sitl_build):
    """The packet clock: the firmware's time and every packet it takes are the bridge's, so the same
    flight twice (other ports, other processes, whatever the machine's load: the bridge waits for every
    answer) is the same flight."""
    first = free_instances(1, BASE + 4)
    motors_a, truth_a, stats_a = _hover(first)
    motors_b, truth_b, stats_b = _hover(free_instances(1, first + 1))
    assert stats_a.motor_packets == stats_a.state_packets == stats_b.state_packets == stats_b.motor_packets
    assert len(motors_a) == len(motors_b) == 2000
    assert motors_a.max() > 0.3  # flying, not a quiet idle that would repeat trivially
    assert np.array_equal(motors_a, motors_b)  # every motor packet, to the last bit
    assert np.array_equal(truth_a, truth_b)
    assert abs(truth_a[-1, 2] - 0.5) < 0.01
