"""``viper-sim vehicle``: start N simulated MAVLink vehicles (PX4 SITL style) and run until Ctrl-C.

``--mission FILE`` stands the drones on that mission's starts (its ``team.starts``, or the ones its
world draws from its seed), on its map, at its arena scale, with its airframe, model and ports:
a simulated rehearsal of a real flight (``vehicles.kind: real``) needs no hand alignment.
``--starts "x,y;x,y"`` (map metres) stands them anywhere else.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from viper_sim.cli_args import float_in, int_in, output_dir, seed
from viper_sim.errors import ConfigError, ViperError
from viper_sim.mavlink.choices import VEHICLE_AUTOPILOTS, VEHICLE_MODELS
from viper_sim.sim.airframe import AIRFRAMES
from viper_sim.sim.arena_frame import ArenaFrame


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
    p.add_argument("--count", type=int_in(1, 64), default=None, help="vehicles (default 1, or the mission's team)")
    p.add_argument("--airframe", default=None, choices=AIRFRAMES, help="default crazyflie2, or the mission's")
    p.add_argument("--port-base", type=int_in(1024, 65000), default=None,
                   help="vehicle i sends to udp 127.0.0.1:PORT_BASE+i (connect with udpin://127.0.0.1:PORT); "
                        "default 14540, or the mission's vehicles.port_base")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--map", help="map file (.png or .npy): walls in MuJoCo, geofence around it")
    src.add_argument("--seed", type=seed, help="generate a dungeon map with this seed")
    src.add_argument("--mission", help="a mission file: its map, starts, scale, team, model and ports")
    p.add_argument("--starts", default=None, help="drone starts in map metres, 'x,y;x,y;...' (one per vehicle)")
    p.add_argument("--model", default=None, choices=VEHICLE_MODELS,
                   help="default kinematic, or the mission's vehicles.model")
    p.add_argument("--autopilot", default="px4", choices=VEHICLE_AUTOPILOTS,
                   help="present the vehicles as PX4 (default) or ArduPilot (ArduCopter's modes)")
    p.add_argument("--speed", type=_speed, default="realtime", help="realtime, max, or a factor of real time")
    p.add_argument("--arena-scale", type=float_in(1e-3, 10), default=None,
                   help="arena metres per map metre (default 1, or the mission's flight.arena_scale)")
    p.add_argument("--gcs-port", type=int_in(1024, 65535), default=None,
                   help="also talk to a ground station on udp 127.0.0.1:PORT (QGroundControl: 14550)")
    p.add_argument("--signing-key", default=None, help="MAVLink 2 signing key, 64 hex digits")
    p.add_argument("--tlog-dir", type=output_dir, default=None, help="write one .tlog per vehicle link here")
    p.add_argument("--every", type=float_in(0.1, 3600), default=5.0, help="seconds between status lines")
    p.add_argument("--duration", type=float_in(0.1, None), default=None, help="stop after this many seconds")
    p.set_defaults(func=_vehicle)


def parse_starts(text: str, count: int | None, option: str = "--starts") -> list[list[float]]:
    """'x,y;x,y' -> [[x, y], ...] (map metres); one ConfigError sentence for anything else."""
    try:
        starts = [[float(v) for v in pair.split(",")] for pair in text.split(";")]
    except ValueError:
        starts = []
    if not starts or (count is not None and len(starts) != count) or any(
            len(xy) != 2 or not all(math.isfinite(v) for v in xy) for xy in starts):
        n = f"{count} " if count is not None else ""
        raise ConfigError(f"{option} must be {n}'x,y' pairs (map metres) separated by ';', got {text!r}.")
    return starts


def _from_mission(path: str) -> dict:
    """What a rehearsal of the mission needs: map, starts (map metres), team, scale, model, ports."""
    # deferred: the CLI imports every command module at start; a command's code loads when it runs
    from viper_sim.missions.mission import Mission

    mission = Mission.from_file(path)
    sp = mission.spec
    return {"occ": mission.validate().occ, "starts": mission.start_xy(), "count": sp.team.size,
            "airframe": sp.team.airframe, "arena_scale": sp.flight.arena_scale, "model": sp.vehicles.model,
            "port_base": sp.vehicles.port_base, "wall_height": sp.flight.wall_height_m,
            "alt_max_m": sp.vehicles.alt_max_m}   # the geofence's ceiling: the mission's, or its take-off is refused


def _vehicle(args) -> int:
    import numpy as np

    # deferred: the CLI imports every command module at start; a command's code loads when it runs
    from viper_sim.maps import generate_dungeon, load_map
    from viper_sim.mavlink.link import signing_key_bytes
    from viper_sim.mavlink.vehicle import start_fleet

    key = signing_key_bytes(args.signing_key, "--signing-key")
    got = _from_mission(args.mission) if args.mission else {}
    occ = got["occ"] if got else (load_map(args.map) if args.map else generate_dungeon(args.seed)
                                  if args.seed is not None else None)
    count = args.count or got.get("count") or (len(parse_starts(args.starts, None)) if args.starts else 1)
    airframe = args.airframe or got.get("airframe", "crazyflie2")
    model = args.model or got.get("model", "kinematic")
    port_base = args.port_base or got.get("port_base", 14540)
    frame = ArenaFrame(args.arena_scale or got.get("arena_scale", 1.0))
    starts = parse_starts(args.starts, count) if args.starts else got.get("starts")
    if starts is not None and len(starts) != count:
        raise ViperError(f"--count {count} but the mission {args.mission} has {len(starts)} starts.")
    starts_enu = None if starts is None else np.c_[frame.map_to_arena(np.asarray(starts, float)), np.zeros(count)]
    fleet = start_fleet(count, airframe=airframe, model=model, port_base=port_base, occupancy_map=occ,
                        starts_enu=starts_enu, speed=args.speed, gcs_port=args.gcs_port, signing_key=key,
                        tlog_dir=args.tlog_dir, arena_scale=frame.arena_scale, wall_height=got.get("wall_height", 0.5),
                        autopilot=args.autopilot, alt_max_m=got.get("alt_max_m"))
    presents = "" if args.autopilot == "px4" else f", as {args.autopilot}"
    print(f"{count} x {airframe} ({model}{presents}, speed {args.speed}) on udp 127.0.0.1:"
          f"{port_base}..{port_base + count - 1}"
          + (f", ground station 127.0.0.1:{args.gcs_port}" if args.gcs_port else "")
          + (f", map {occ.name}" if occ is not None else "")
          + (f", standing on {Path(args.mission).name}'s starts" if args.mission and not args.starts else "")
          + "; Ctrl-C stops", flush=True)
    for i, p in enumerate(fleet.origins_enu):
        m = frame.arena_to_map(p)
        print(f"vehicle {i} (port {port_base + i}) stands at arena ({p[0]:.3f}, {p[1]:.3f}) m = map "
              f"({m[0]:.3f}, {m[1]:.3f}) m", flush=True)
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
