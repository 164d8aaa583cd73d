"""The fleet: N simulated vehicles stepped in one background thread, and ``start_fleet``, which builds them."""

from __future__ import annotations

import math
import select
import threading
import time
from pathlib import Path

import numpy as np

from viper_sim.errors import ConfigError
from viper_sim.mavlink.choices import VEHICLE_AUTOPILOTS, VEHICLE_MODELS
from viper_sim.mavlink.frames import GeodeticHome
from viper_sim.mavlink.link import open_link
from viper_sim.mavlink.models import KinematicModel, MujocoModel
from viper_sim.mavlink.vehicle.parameters import starting_params
from viper_sim.mavlink.vehicle.sim_vehicle import SimVehicle
from viper_sim.sim.arena_frame import ArenaFrame

MODELS = VEHICLE_MODELS
AUTOPILOTS = VEHICLE_AUTOPILOTS   # what the vehicles present themselves as (modes, HEARTBEAT autopilot)


def _speed_factor(speed) -> float:
    if speed == "max":
        return math.inf
    if speed == "realtime":
        return 1.0
    if isinstance(speed, (int, float)) and not isinstance(speed, bool) and math.isfinite(speed) and speed > 0:
        return float(speed)
    raise ConfigError(f"speed must be 'realtime', 'max' or a positive number of times real time, got {speed!r}.")


class VehicleFleet:
    """N simulated vehicles in one background thread; ``stop()`` ends the thread and closes every link."""

    def __init__(self, model, origins_arena: np.ndarray, *, port_base: int, gcs_port: int | None, home: GeodeticHome,
                 speed, signing_key, tlog_dir, params: list[dict], cells: int = 1, host: str = "127.0.0.1",
                 autopilot: str = "px4", homes_arena: np.ndarray | None = None) -> None:
        if autopilot not in AUTOPILOTS:
            raise ConfigError(f"autopilot must be one of {', '.join(AUTOPILOTS)}, got {autopilot!r}.")
        self.autopilot = autopilot
        self.model = model
        self.n = model.n
        self.origins_enu = np.asarray(origins_arena, dtype=float)   # each local NED frame's origin, arena ENU
        self.homes_enu = self.origins_enu.copy() if homes_arena is None else np.asarray(homes_arena, dtype=float)
        self.home = home
        self.port_base, self.gcs_port = port_base, gcs_port
        self.factor = _speed_factor(speed)
        self.cells = cells   # battery cells in series, for the voltages reported
        self._lock = threading.Lock()
        self._refresh_state()
        self.vehicles: list[SimVehicle] = []
        self._links = []
        try:
            for i in range(self.n):
                links = []
                for port, kind in ((port_base + i, "client"), (gcs_port, "gcs")):
                    if port is None:
                        continue
                    tlog = None if tlog_dir is None else Path(tlog_dir) / f"vehicle{i + 1}_{kind}.tlog"
                    link = open_link(f"udpout:{host}:{port}", source_system=i + 1, source_component=1,
                                     tlog_path=tlog, signing_key=signing_key)
                    links.append(link)
                    self._links.append(link)
                self.vehicles.append(SimVehicle(i, self, links, self.origins_enu[i], params[i], self.homes_enu[i]))
        except Exception:
            self._close_links()
            raise
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self.ticks = 0
        self._thread = threading.Thread(target=self._run, name="viper-vehicles", daemon=True)
        self._thread.start()

    # ---- the loop -------------------------------------------------------------------------------------
    def _refresh_state(self) -> None:
        m = self.model
        self._positions, self._velocities = m.positions(), m.velocities()
        self._quaternions, self._rates = m.quaternions(), m.body_rates()
        self._rows = list(zip(self._positions.tolist(), self._velocities.tolist(), self._quaternions.tolist(),
                              self._rates.tolist()))

    def _run(self) -> None:
        wall0, sim0 = time.monotonic(), self.model.time
        try:
            while not self._stop.is_set():
                with self._lock:
                    for v in self.vehicles:
                        v.poll()
                        v.tick()
                    self.model.step()
                    self._refresh_state()
                    for v in self.vehicles:
                        v.send_telemetry()
                    self.ticks += 1
                if math.isfinite(self.factor):
                    ahead = (self.model.time - sim0) / self.factor - (time.monotonic() - wall0)
                    if ahead > 0:
                        self._wait_answering(ahead)
                    elif ahead < -1.0:   # fell behind (a slow CPU): pace from now rather than rush to catch up
                        wall0, sim0 = time.monotonic(), self.model.time
                elif self.ticks % 10 == 0:
                    time.sleep(0)   # let the other threads of this process (a hand-off, a test) run
        except BaseException as exc:  # noqa: BLE001 - kept for the caller; the loop must not die silently
            self.error = exc
        finally:
            self._close_links()

    def _wait_answering(self, seconds: float) -> None:
        """Sleep until the next tick, but answer whatever arrives meanwhile (a command waits no tick)."""
        end = time.monotonic() + seconds
        sockets = {link.port.fileno(): v for v in self.vehicles for link in v.links if hasattr(link, "port")}
        while not self._stop.is_set():
            left = end - time.monotonic()
            if left <= 0:
                return
            try:
                ready, _, _ = select.select(list(sockets), [], [], left)
            except (OSError, ValueError):   # a socket closed under us: just sleep
                self._stop.wait(left)
                return
            with self._lock:
                for fd in ready:
                    sockets[fd].poll()

    def _close_links(self) -> None:
        for link in self._links:
            try:
                link.close()
            except OSError:
                pass

    # ---- the caller's view ------------------------------------------------------------------------------
    @property
    def sim_time(self) -> float:
        return self.model.time

    def truth_positions_enu(self) -> np.ndarray:
        """(n, 3) true positions, arena ENU metres."""
        with self._lock:
            return self.model.positions()

    def ports(self) -> list[int]:
        return [self.port_base + i for i in range(self.n)]

    def status(self) -> list[dict]:
        """One line per vehicle, for the CLI and for tests."""
        with self._lock:
            return [{"sysid": v.sysid, "port": self.port_base + v.index, "armed": v.armed,
                     "mode": v.mode_name(), "position_enu": self._positions[v.index].copy(),
                     "landed": not v.in_air()} for v in self.vehicles]

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def __enter__(self) -> "VehicleFleet":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def start_fleet(count: int, *, airframe: str = "crazyflie2", model: str = "kinematic", port_base: int = 14540,
                occupancy_map=None, starts_enu=None, speed="max", home: GeodeticHome | None = None,
                gcs_port: int | None = None, signing_key: bytes | None = None, tlog_dir=None, seed: int = 0,
                arena_scale: float = 1.0, wall_height: float = 0.5, alt_max_m: float | None = None,
                params: dict | None = None, autopilot: str = "px4", local_frame: str = "takeoff") -> VehicleFleet:
    """Start ``count`` simulated vehicles (background thread); see the package docstring.

    starts_enu: (count, 3) take-off points in arena metres (default: free cells near the map's start,
    or a row 1 m apart without a map). With a map the geofence is its extent (arena metres) and
    ``alt_max_m`` (default 3 wall heights); ``params`` overrides any parameter (px4.PARAMS names).
    ``model="mujoco"`` drones must stand clear of the walls (their rotor tips: the airframe's radius): a
    start closer is refused in one sentence naming the wall's cell. ``autopilot``: ``px4`` or ``ardupilot``
    (ArduCopter's modes and HEARTBEAT, for ground software that speaks ArduPilot). ``local_frame``:
    ``takeoff`` (each vehicle's LOCAL_POSITION_NED from its own take-off point, as an EKF starts) or ``arena``
    (one shared frame from the arena origin, as a motion-capture or lighthouse system gives; home is still the
    take-off point).
    """
    from viper_sim.sim.airframe import load_airframe

    if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= 200:
        raise ConfigError(f"vehicle count must be an integer in 1..200, got {count!r}.")
    if model not in MODELS:
        raise ConfigError(f"vehicle model must be one of {MODELS}, got {model!r}.")
    if isinstance(port_base, bool) or not isinstance(port_base, int) or not 1024 <= port_base <= 65535 - count:
        raise ConfigError(f"port_base must be an integer in 1024..{65535 - count}, got {port_base!r}.")
    if gcs_port is not None and (not isinstance(gcs_port, int) or not 1024 <= gcs_port <= 65535):
        raise ConfigError(f"gcs_port must be an integer in 1024..65535, got {gcs_port!r}.")
    frame = ArenaFrame(arena_scale)  # the map <-> arena transform (and its one check of the scale)
    _speed_factor(speed)
    airframe_info = load_airframe(airframe)  # ConfigError for an unknown airframe
    home = GeodeticHome() if home is None else home
    if starts_enu is None:
        if occupancy_map is not None:
            from viper_sim.sim.scene import default_starts

            hull = float(np.hypot(*airframe_info.rotor_xy[0])) + 0.03
            xy = frame.map_to_arena(default_starts(occupancy_map, count, 0.3 / arena_scale, hull / arena_scale))
        else:
            xy = np.stack([np.arange(count, dtype=float), np.zeros(count)], axis=1)
        starts = np.column_stack([xy, np.zeros(count)])
    else:
        starts = np.asarray(starts_enu, dtype=float)
        if starts.shape != (count, 3) or not np.isfinite(starts).all():
            raise ConfigError(f"starts_enu must be a finite ({count}, 3) array of arena metres, got shape "
                              f"{starts.shape}.")
        if occupancy_map is not None and not occupancy_map.is_free_world(frame.arena_to_map(starts[:, :2])).all():
            raise ConfigError(f"starts_enu {starts[:, :2].round(3).tolist()} (arena metres) are not all in free cells "
                              f"of {occupancy_map.name}.")
        if occupancy_map is not None and model == "mujoco":
            from viper_sim.mavlink.safety import check_fits

            check_fits(occupancy_map, frame.arena_to_map(starts[:, :2]), arena_scale, airframe, 0.0, "vehicle")
    if autopilot not in AUTOPILOTS:
        raise ConfigError(f"autopilot must be one of {', '.join(AUTOPILOTS)}, got {autopilot!r}.")
    if local_frame not in ("takeoff", "arena"):
        raise ConfigError(f"local_frame must be takeoff or arena, got {local_frame!r}.")
    if model == "mujoco":
        sim_model = MujocoModel(starts, frame=frame, occupancy_map=occupancy_map, airframe=airframe,
                                wall_height=wall_height)
        homes = sim_model.positions()   # resting on the floor: the local origin is where the EKF would start
    else:
        sim_model = KinematicModel(starts)
        homes = starts.copy()
    origins = homes.copy() if local_frame == "takeoff" else np.zeros_like(homes)
    del seed  # both models are deterministic; kept for the contract (noise would take it)
    fleet_params = starting_params(airframe, origins, occupancy_map, frame,
                                   3 * wall_height if alt_max_m is None else alt_max_m, params)
    fleet = VehicleFleet(sim_model, origins, port_base=port_base, gcs_port=gcs_port, home=home, speed=speed,
                         signing_key=signing_key, tlog_dir=tlog_dir, params=fleet_params,
                         cells=4 if airframe_info.mass > 0.5 else 1, autopilot=autopilot, homes_arena=homes)
    return fleet
