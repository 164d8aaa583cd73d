"""Test peers for the MAVLink tests: a lossy loopback relay, a fuzzer, free ports, waiting helpers.

Everything binds and sends to 127.0.0.1 only.
"""

from __future__ import annotations

import os
import random
import select
import socket
import struct
import threading
import time

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

HOST = "127.0.0.1"


def free_udp_ports(count: int) -> int:
    """A base port such that base .. base+count-1 are free UDP ports on loopback right now."""
    for _ in range(200):
        base = random.Random().randrange(20000, 60000 - count)
        socks = []
        try:
            for p in range(base, base + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind((HOST, p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no run of free UDP ports found")


def wait_for(condition, timeout_s: float, what: str, poll_s: float = 0.01):
    """Poll until condition() is truthy; AssertionError naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")


class LossyRelay:
    """UDP relay between a vehicle and its client that drops a fraction of the packets each way.

    The vehicle sends to ``vehicle_port`` (the relay's port, where the client would be); the relay
    forwards to the client at ``client_port`` from its own socket and sends the client's answers back
    to the vehicle's address. ``loss`` of the datagrams are dropped in each direction (seeded).
    Each direction has its own random stream, so whether its k-th datagram is dropped depends on k
    only, not on how the two directions' traffic interleaved in time (with one shared stream, the
    few client-to-vehicle datagrams of a short exchange sometimes drew no drop at all).
    """

    def __init__(self, vehicle_port: int, client_port: int, loss: float = 0.2, seed: int = 0) -> None:
        self.loss = float(loss)
        self.rng = {d: random.Random(f"{seed}:{d}") for d in ("to_client", "to_vehicle")}
        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_side.bind((HOST, vehicle_port))
        self.client_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.client_side.bind((HOST, 0))
        self.client_addr = (HOST, client_port)
        self.vehicle_addr = None
        self.forwarded = {"to_client": 0, "to_vehicle": 0}
        self.dropped = {"to_client": 0, "to_vehicle": 0}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lossy-relay", daemon=True)
        self._thread.start()

    def _pass(self, direction: str) -> bool:
        if self.rng[direction].random() < self.loss:
            self.dropped[direction] += 1
            return False
        self.forwarded[direction] += 1
        return True

    def _run(self) -> None:
        socks = [self.vehicle_side, self.client_side]
        while not self._stop.is_set():
            ready, _, _ = select.select(socks, [], [], 0.05)
            for s in ready:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:
                    continue
                try:
                    if s is self.vehicle_side:
                        self.vehicle_addr = addr
                        if self._pass("to_client"):
                            self.client_side.sendto(data, self.client_addr)
                    elif self.vehicle_addr is not None and self._pass("to_vehicle"):
                        self.vehicle_side.sendto(data, self.vehicle_addr)
                except OSError:
                    pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.vehicle_side.close()
        self.client_side.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def fuzz_packets(rng: random.Random, count: int, target_system: int = 1) -> list[bytes]:
    """Garbage a vehicle must survive: random bytes, truncated and bit-flipped packets, wrong CRCs,
    lying length fields, and well-formed messages with random field values."""
    mav = mavutil.mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
    valid = [
        mav.command_long_encode(target_system, 1, rng.randrange(0, 65536), 0,
                                *[rng.choice([float("nan"), float("inf"), -1e30, rng.uniform(-1e6, 1e6)])
                                  for _ in range(7)]),
        mav.mission_item_int_encode(target_system, 1, rng.randrange(0, 65536), rng.randrange(0, 256),
                                    rng.choice([16, 21, 22, rng.randrange(0, 65536)]), 0, 1, float("nan"),
                                    rng.uniform(-1e9, 1e9), 0.0, 0.0, rng.randrange(-2**31, 2**31),
                                    rng.randrange(-2**31, 2**31), rng.uniform(-1e9, 1e9)),
        mav.mission_count_encode(target_system, 1, rng.randrange(0, 65536), rng.randrange(0, 256)),
        mav.set_position_target_local_ned_encode(0, target_system, 1, rng.randrange(0, 256), rng.randrange(0, 65536),
                                                 *[rng.choice([float("nan"), rng.uniform(-1e9, 1e9)])
                                                   for _ in range(11)]),
        mav.param_set_encode(target_system, 1, bytes(rng.randrange(32, 127) for _ in range(16)),
                             rng.uniform(-1e9, 1e9), rng.randrange(0, 256)),
        mav.param_request_read_encode(target_system, 1, b"NAV_ACC_RAD", rng.randrange(-32768, 32768)),
        mav.mission_request_int_encode(target_system, 1, rng.randrange(0, 65536), rng.randrange(0, 256)),
    ]
    out = []
    for _ in range(count):
        kind = rng.randrange(6)
        if kind == 0:
            out.append(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
            continue
        buf = bytearray(rng.choice(valid).pack(mav))
        if kind == 1:
            buf = buf[:rng.randrange(1, len(buf))]                       # truncated
        elif kind == 2:
            i = rng.randrange(len(buf))
            buf[i] ^= 1 << rng.randrange(8)                              # one bit flipped
        elif kind == 3:
            buf[-1] ^= 0xFF                                              # wrong CRC
        elif kind == 4:
            buf[1] = rng.randrange(256)                                  # the length field lies
        out.append(bytes(buf))                                           # kind 5: well-formed, wild fields
    out.append(b"\xfd" + struct.pack("<B", 255) + b"\x00" * 3)         # a header promising 255 bytes, then nothing
    return out
