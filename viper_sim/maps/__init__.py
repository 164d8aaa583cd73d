"""Maps: the occupancy grid, the seeded dungeon generator, PNG/NPY I/O and validation."""

from viper_sim.maps.occupancy import FREE, OCCUPIED, OccupancyMap

__all__ = ["FREE", "OCCUPIED", "OccupancyMap"]
