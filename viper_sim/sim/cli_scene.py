"""``viper-sim scene``: extrude a map into a MuJoCo scene XML that mujoco.viewer opens."""

from __future__ import annotations

from viper_sim.cli_args import float_in, int_in, output_file, seed
from viper_sim.errors import ConfigError
from viper_sim.sim.airframe import AIRFRAMES
from viper_sim.sim.textures import FLOOR_TEXTURES


def register(subparsers) -> None:
    p = subparsers.add_parser("scene", help="write a MuJoCo scene (walls, textured floor, drones) from a map")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--map", help="map file (.png or .npy)")
    src.add_argument("--seed", type=seed, help="generate a dungeon map with this seed")
    p.add_argument("--drones", type=int_in(1, 64), default=1)
    p.add_argument("--airframe", default="crazyflie2", choices=AIRFRAMES)
    p.add_argument(
        "--arena-scale", type=float_in(1e-3, 10), default=0.04, help="arena metres per map metre (0.04: 100 m -> 4 m)"
    )
    p.add_argument("--wall-height", type=float_in(0.01, 100), default=0.5, help="arena metres")
    p.add_argument("--floor", default="noise", choices=FLOOR_TEXTURES)
    p.add_argument("--texture-seed", type=seed, default=0)
    p.add_argument(
        "--out", type=output_file, required=True, help="scene XML path (the floor texture PNG goes beside it)"
    )
    p.set_defaults(func=_scene)


def _scene(args) -> int:
    # deferred: the CLI imports every command module at start; a command's code loads when it runs
    from viper_sim.maps import generate_dungeon, load_map
    from viper_sim.sim.arena_frame import ArenaFrame
    from viper_sim.sim.scene import build_scene

    occ = load_map(args.map) if args.map else generate_dungeon(args.seed)
    frame = ArenaFrame(args.arena_scale)
    try:
        scene = build_scene(
            occ,
            args.drones,
            airframe=args.airframe,
            frame=frame,
            wall_height=args.wall_height,
            floor_texture=args.floor,
            texture_seed=args.texture_seed,
        )
    except ConfigError as exc:
        # The library asks its caller for explicit starts; this command cannot take them: name its options.
        if "pass starts explicitly" not in str(exc):
            raise
        reason = str(exc).split("; pass starts explicitly")[0]
        raise ConfigError(
            f"{reason} at --arena-scale {args.arena_scale:g} with --drones {args.drones}; "
            f"raise --arena-scale or lower --drones."
        ) from None
    path = scene.write_xml(args.out)
    width, height = frame.map_to_arena(occ.size_m)
    print(
        f"{occ.name}: {occ.rows} x {occ.cols} cells -> {scene.n_walls} wall boxes, {args.drones} x {args.airframe}, "
        f"arena {width:.2f} x {height:.2f} m"
    )
    print(f"wrote {path}; view with: python -m mujoco.viewer --mjcf={path}")
    return 0
