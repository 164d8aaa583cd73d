"""``viper-sim vehicle``: start N simulated MAVLink vehicles (PX4 SITL style) and run until Ctrl-C."""

from __future__ import annotations

import argparse
import math
import time

from viper_sim.cli_args import float_in, int_in, output_dir, seed
from viper_sim.sim.airframe import AIRFRAMES


def _speed(text: str):
    if text in ("realtime", "max"):
        return text
    try:
        return float_in(0.01, 1000.0)(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"must be realtime, max or a factor of real time in [0.01, 1000], "
                                         f"got {text!r}") from None


def register(subparsers) -> None:
    p = subparsers.add_parser("vehicle", help="simulated MAVLink vehicles that MAVSDK, QGroundControl or MAVProxy fly")
    p.add_argument("--count", type=int_in(1, 64), default=1)
    p.add_argument("--airframe", default="crazyflie2", choices=AIRFRAMES)
    p.add_argument("--port-base", type=int_in(1024, 65000), default=14540,
                   help="vehicle i sends to udp 127.0.0.1:PORT_BASE+i (connect with udpin://127.0.0.1:PORT)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--map", help="map file (.png or .npy): walls in MuJoCo, geofence around it")
    src.add_argument("--seed", type=seed, help="generate a dungeon map with this seed")
    p.add_argument("--model", default="kinematic", choices=("kinematic", "mujoco"))
    p.add_argument("--speed", type=_speed, default="realtime", help="realtime, max, or a factor of real time")
    p.add_argument("--arena-scale", type=float_in(1e-3, 10), default=1.0, help="arena metres per map metre")
    p.add_argument("--gcs-port", type=int_in(1024, 65535), default=None,
                   help="also talk to a ground station on udp 127.0.0.1:PORT (QGroundControl: 14550)")
    p.add_argument("--signing-key", default=None, help="MAVLink 2 signing key, 64 hex digits")
    p.add_argument("--tlog-dir", type=output_dir, default=None, help="write one .tlog per vehicle link here")
    p.add_argument("--every", type=float_in(0.1, 3600), default=5.0, help="seconds between status lines")
    p.add_argument("--duration", type=float_in(0.1, None), default=None, help="stop after this many seconds")
    p.set_defaults(func=_vehicle)


def _vehicle(args) -> int:
    from viper_sim.errors import ViperError
    from viper_sim.maps import generate_dungeon, load_map
    from viper_sim.mavlink.link import signing_key_bytes
    from viper_sim.mavlink.vehicle import start_fleet

    key = signing_key_bytes(args.signing_key, "--signing-key")
    occ = load_map(args.map) if args.map else generate_dungeon(args.seed) if args.seed is not None else None
    fleet = start_fleet(args.count, airframe=args.airframe, model=args.model, port_base=args.port_base,
                        occupancy_map=occ, speed=args.speed, gcs_port=args.gcs_port, signing_key=key,
                        tlog_dir=args.tlog_dir, arena_scale=args.arena_scale)
    print(f"{args.count} x {args.airframe} ({args.model}, speed {args.speed}) on udp 127.0.0.1:"
          f"{args.port_base}..{args.port_base + args.count - 1}"
          + (f", ground station 127.0.0.1:{args.gcs_port}" if args.gcs_port else "")
          + (f", map {occ.name}" if occ is not None else "") + "; Ctrl-C stops", flush=True)
    start = time.monotonic()
    try:
        while args.duration is None or time.monotonic() - start < args.duration:
            left = math.inf if args.duration is None else args.duration - (time.monotonic() - start)
            time.sleep(max(0.0, min(args.every, left)))
            if fleet.error is not None:
                raise ViperError(f"the vehicle loop stopped: {fleet.error}")
            for s in fleet.status():
                x, y, z = s["position_enu"]
                print(f"t={fleet.sim_time:8.2f} s  sysid {s['sysid']:3d}  port {s['port']}  "
                      f"{'armed' if s['armed'] else 'disarmed':8s} {s['mode']:8s} ENU ({x:7.2f}, {y:7.2f}, {z:6.2f}) m",
                      flush=True)
    finally:
        fleet.stop()
    return 0
