"""``viper-sim scene``: extrude a map into a MuJoCo scene XML that mujoco.viewer opens."""

from __future__ import annotations

from viper_sim.errors import ConfigError
from viper_sim.sim.airframe import AIRFRAMES
from viper_sim.sim.textures import FLOOR_TEXTURES


def register(subparsers) -> None:
    p = subparsers.add_parser("scene", help="write a MuJoCo scene (walls, textured floor, drones) from a map")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--map", help="map file (.png or .npy)")
    src.add_argument("--seed", type=int, help="generate a dungeon map with this seed")
    p.add_argument("--drones", type=int, default=1)
    p.add_argument("--airframe", default="crazyflie2", choices=AIRFRAMES)
    p.add_argument("--arena-scale", type=float, default=0.04, help="arena metres per map metre (0.04: 100 m -> 4 m)")
    p.add_argument("--wall-height", type=float, default=0.5, help="arena metres")
    p.add_argument("--floor", default="noise", choices=FLOOR_TEXTURES)
    p.add_argument("--texture-seed", type=int, default=0)
    p.add_argument("--out", required=True, help="scene XML path (the floor texture PNG goes beside it)")
    p.set_defaults(func=_scene)


def _scene(args) -> int:
    from viper_sim.maps import generate_dungeon, load_map
    from viper_sim.sim.scene import build_scene

    if args.drones < 1:
        raise ConfigError(f"--drones must be at least 1, got {args.drones}.")
    occ = load_map(args.map) if args.map else generate_dungeon(args.seed)
    scene = build_scene(occ, args.drones, airframe=args.airframe, arena_scale=args.arena_scale,
                        wall_height=args.wall_height, floor_texture=args.floor, texture_seed=args.texture_seed)
    path = scene.write_xml(args.out)
    print(f"{occ.name}: {occ.rows} x {occ.cols} cells -> {scene.n_walls} wall boxes, {args.drones} x {args.airframe}, "
          f"arena {occ.size_m[0] * args.arena_scale:.2f} x {occ.size_m[1] * args.arena_scale:.2f} m")
    print(f"wrote {path}; view with: python -m mujoco.viewer --mjcf={path}")
    return 0
