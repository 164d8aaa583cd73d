"""Maps: the occupancy grid, the seeded dungeon generator, PNG/NPY I/O and validation."""

from viper_sim.maps.dungeon import generate_dungeon
from viper_sim.maps.io import load_map, save_map, save_npy, save_viper_png
from viper_sim.maps.occupancy import FREE, OCCUPIED, OccupancyMap
from viper_sim.maps.render import render_map_png
from viper_sim.maps.validate import count_islands, free_components, has_obstacle_border, validate_map

__all__ = [
    "FREE",
    "OCCUPIED",
    "OccupancyMap",
    "count_islands",
    "free_components",
    "generate_dungeon",
    "has_obstacle_border",
    "load_map",
    "render_map_png",
    "save_map",
    "save_npy",
    "save_viper_png",
    "validate_map",
]
