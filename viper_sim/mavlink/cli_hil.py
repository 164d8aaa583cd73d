"""``viper-sim hil``: PX4 or ArduPilot (SITL or a bench flight controller) flies the MuJoCo drones.

    viper-sim hil --autopilot px4 --count 1 --airframe x500            # then: make px4_sitl none_iris
    viper-sim hil --autopilot ardupilot --count 1 --airframe x500      # then: sim_vehicle.py -f JSON:127.0.0.1
    viper-sim hil --autopilot px4 --realtime --serial /dev/ttyACM0:921600   # HITL, PX4 with SYS_HITL=1

Runs until Ctrl-C (or ``--duration`` seconds of simulated time), printing each vehicle's state
and its late steps every ``--status-every`` seconds. See ``viper_sim/mavlink/HIL.md``.
"""

from __future__ import annotations

import math

from viper_sim.cli_args import float_in, int_in, positive_float, seed
from viper_sim.errors import ConfigError
from viper_sim.estimation.sensor_modes import NOISE_PRESETS
from viper_sim.mavlink.choices import HIL_AUTOPILOTS
from viper_sim.sim.airframe import AIRFRAMES

MAX_VEHICLES = 16
# The bridges' own limit on port_base; the highest port used, port_base + 10 * 15 (ArduPilot), stays below 65536.
PORT_BASE_MAX = 65000


def register(subparsers) -> None:
    p = subparsers.add_parser("hil", help="HIL/SITL bridge: PX4, ArduPilot or Betaflight flies the MuJoCo drones")
    p.add_argument("--autopilot", required=True, choices=HIL_AUTOPILOTS)
    p.add_argument("--count", type=int_in(1, MAX_VEHICLES), default=1, help="drones in the scene, one autopilot each")
    p.add_argument("--airframe", choices=AIRFRAMES, help="default x500 (PX4, ArduPilot), whoop75 (Betaflight)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--map", help="map file (.png or .npy) whose walls go into the scene (default: open floor)")
    src.add_argument("--seed", type=seed, help="generate a dungeon map with this seed")
    p.add_argument("--tiles", type=int_in(5, 40), default=8,
                   help="generated map: tiles x tiles of 5 m (a mission's map.tiles)")
    p.add_argument("--arena-scale", type=float_in(1e-3, 10), default=0.2, help="arena metres per map metre")
    p.add_argument("--wall-height", type=float_in(0.01, 100), default=0.5,
                   help="arena metres (lower than the flight: mock-up walls)")
    p.add_argument("--starts", help="drone starts in map metres, 'x,y;x,y;...' (as a mission's team.starts); "
                                    "default: near the map's start cell")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="lockstep", action="store_true", default=True,
                      help="simulated time waits for the autopilot (SITL; the default)")
    mode.add_argument("--realtime", dest="lockstep", action="store_false",
                      help="paced by the wall clock (a flight controller over serial)")
    p.add_argument("--serial", help="PX4 HITL serial device, e.g. /dev/ttyACM0:921600 (implies --realtime)")
    p.add_argument("--port-base", type=int_in(1024, PORT_BASE_MAX),
                   help="first port (default 4560 for PX4, 9002 for ArduPilot)")
    p.add_argument("--host", default="127.0.0.1", help="address the bridge listens on")
    p.add_argument("--late-timeout", type=float_in(0, 60, lo_open=True), default=0.25,
                   help="s to wait for an answer before going on")
    p.add_argument("--no-gps", action="store_true", help="indoor flight: no HIL_GPS (flow and range only)")
    p.add_argument("--noise", default="full", choices=NOISE_PRESETS)
    p.add_argument("--home", help="geodetic home LAT,LON,ALT (deg, deg, m AMSL); default PX4 SITL's Zurich")
    p.add_argument("--duration", type=positive_float, help="stop after this many seconds of simulated time")
    p.add_argument("--status-every", type=float_in(0, 3600), default=1.0,
                   help="wall-clock seconds between status lines")
    bf = p.add_argument_group("betaflight (SITL started, configured and flown through RC by viper-sim)")
    bf.add_argument("--height", type=float_in(0.1, 3), default=0.5, help="hover height, m")
    bf.add_argument("--square", type=float_in(0, 5), default=0.0, help="fly a square of this side (m) first")
    bf.add_argument("--cli-file", help="Betaflight CLI file (default controllers/betaflight_whoop.cli)")
    p.set_defaults(func=_hil)


def _home(text: str | None):
    from viper_sim.mavlink.frames import GeodeticHome

    if text is None:
        return GeodeticHome()
    try:
        lat, lon, alt = (float(x) for x in text.split(","))
    except ValueError:
        raise ConfigError(f"--home must be LAT,LON,ALT (three numbers), got {text!r}.") from None
    return GeodeticHome(lat, lon, alt)


def _starts(text: str | None, count: int):
    if text is None:
        return None
    try:
        starts = [[float(v) for v in pair.split(",")] for pair in text.split(";")]
    except ValueError:
        starts = []
    if len(starts) != count or any(len(xy) != 2 or not all(math.isfinite(v) for v in xy) for xy in starts):
        raise ConfigError(f"--starts must be {count} 'x,y' pairs (map metres) separated by ';', got {text!r}.")
    return starts


def _hil(args) -> int:
    from viper_sim.mavlink.ardupilot_bridge import DEFAULT_PHYSICS_DT, ArduPilotBridge, ArduPilotBridgeConfig
    from viper_sim.mavlink.hil_sensors import HilSensorConfig
    from viper_sim.mavlink.px4_bridge import Px4Bridge, Px4BridgeConfig

    if args.serial and args.autopilot != "px4":
        raise ConfigError("--serial (HITL) is for PX4; ArduPilot SITL talks JSON over UDP.")
    if args.airframe is None:
        args.airframe = "whoop75" if args.autopilot == "betaflight" else "x500"
    home = _home(args.home)
    starts = _starts(args.starts, args.count)
    sensors = HilSensorConfig(gps=not args.no_gps, noise=args.noise)
    lockstep = args.lockstep and not args.serial
    if args.autopilot == "px4":
        cfg = Px4BridgeConfig(host=args.host, port_base=args.port_base or 4560, lockstep=lockstep,
                              late_timeout_s=args.late_timeout,
                              serial=None if not args.serial else "serial:" + args.serial.removeprefix("serial:"))
    elif args.autopilot == "ardupilot":
        if not args.lockstep:
            raise ConfigError("ArduPilot's JSON interface is lockstepped by its frame count; --realtime is for PX4.")
        cfg = ArduPilotBridgeConfig(host=args.host, port_base=args.port_base or 9002, late_timeout_s=args.late_timeout)

    import numpy as np

    from viper_sim.control.flight_stack import build_flight_stack
    from viper_sim.maps import generate_dungeon, load_map
    from viper_sim.sim.airframe import load_airframe
    from viper_sim.sim.arena_frame import ArenaFrame
    from viper_sim.sim.multirotor import ROTOR_RADIUS

    occ = load_map(args.map) if args.map else (
        generate_dungeon(args.seed, tiles=args.tiles) if args.seed is not None else None)
    timestep = {"px4": 0.002, "ardupilot": DEFAULT_PHYSICS_DT, "betaflight": 0.001}[args.autopilot]
    af = load_airframe(args.airframe)
    span = 2 * (float(np.hypot(*af.rotor_xy[0])) + ROTOR_RADIUS.get(args.airframe, 0.0))  # rotor tip to tip
    frame = ArenaFrame(args.arena_scale)
    # the autopilots are the controllers: the stack is the scene and its physics
    sim = build_flight_stack(occ, args.count, None if starts is None else frame.map_to_arena(starts), frame=frame,
                             airframe=args.airframe, controller=None, wall_height=args.wall_height,
                             timestep=timestep, start_spacing=span + 0.3).sim
    if args.autopilot == "betaflight":
        from viper_sim.mavlink.betaflight_run import hil_betaflight

        return hil_betaflight(sim, args)
    bridge_cls = Px4Bridge if args.autopilot == "px4" else ArduPilotBridge
    with bridge_cls(sim, cfg, sensors, home) as bridge:
        for v in bridge.vehicles:
            print(f"{args.autopilot}[{v.index}] listening on {v.port.address if args.autopilot == 'px4' else v.address}"
                  f" ({'lockstep' if lockstep else 'real time'})", flush=True)
        try:
            bridge.run(args.duration, status_every_s=args.status_every,
                       on_status=lambda lines: print("\n".join(lines), flush=True))
        except KeyboardInterrupt:
            pass
        print("\n".join(bridge.status_lines()), flush=True)
    return 0
