"""The mission schema: one YAML file says which map, team, planner, how real the flight is, and where outputs go.

Built with the project's one config style (``viper_sim.typed_config``): unknown keys,
wrong types and out-of-range values are refused with one sentence naming the dotted
field. :func:`check_mission` adds the rules across fields and files (a start in a wall,
a missing map file or checkpoint, a team size that does not match the starts) before
anything runs or is written. Every field is described in ``missions/README.md``.

Frames and units: map metres (ENU, the map's own frame) for starts; arena metres =
map metres x ``flight.arena_scale`` for everything that flies (altitude, speeds,
acceptance radius, wall height).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, get_args

import numpy as np

from viper_sim.control.config import ControllerKind, load_gains
from viper_sim.errors import ConfigError, MapError, ViperError
from viper_sim.estimation.sensor_modes import AttitudeMode, FlowMode, NoisePreset, PositionFix, SigmaMode
from viper_sim.learning import search_teacher  # noqa: F401 (fills the registry's teacher: entry)
from viper_sim.maps.dungeon import generate_dungeon
from viper_sim.maps.io import load_map
from viper_sim.mavlink.choices import AlignMethod, HandoffMode, VehicleAutopilot, VehicleModel
from viper_sim.missions.movers import check_mavlink
from viper_sim.planners.registry import PlannerChoice, resolve_planner
from viper_sim.pursuit import World, WorldConfig
from viper_sim.pursuit.config import AgentFailure
from viper_sim.sim.airframe import AirframeName
from viper_sim.sim.textures import FloorTexture
from viper_sim.sim.uwb import check_anchors
from viper_sim.typed_config import Checked, bounds, from_dict, read_yaml_mapping, replace_path, to_dict

Fidelity = Literal["ideal", "mujoco", "mujoco+flow", "mavlink", "betaflight", "betaflight+flow"]  # missions/movers.py
FIDELITIES: tuple[str, ...] = get_args(Fidelity)
FLIGHT_FIDELITIES = ("mujoco", "mujoco+flow", "betaflight", "betaflight+flow")


@dataclass(frozen=True)
class MapSpec(Checked):
    file: str | None = None  # a map file (ViPER PNG, PNG, NPY); None: the project's dungeon generator
    seed: int = field(default=0, metadata=bounds(0, 2**31 - 1))  # generator seed
    tiles: int = field(default=8, metadata=bounds(3, 40))  # generated map: tiles x tiles of 5 m
    islands: int = field(default=1, metadata=bounds(0, 8))  # generated map: obstacle islands (loops)
    known: bool = False  # True: the belief starts as the ground truth
    sensor_range_m: float | None = field(default=None, metadata=bounds(0, 1000, lo_open=True))  # None: 20 m


@dataclass(frozen=True)
class TeamSpec(Checked):
    size: int = field(default=3, metadata=bounds(1, 16))
    airframe: AirframeName = "crazyflie2"  # whoop75: flight.fidelity betaflight
    # (x, y) map metres per agent, each snapped to the nearest viewpoint node; None: drawn near the start marker
    starts: tuple[tuple[float, float], ...] | None = None


@dataclass(frozen=True)
class SimulatedEvader(Checked):
    kind: Literal["random_walk", "worst_case"] = "worst_case"
    count: int = field(default=1, metadata=bounds(1, 100))
    speed_m_per_step: float = field(default=8.0, metadata=bounds(0, 1000, lo_open=True))  # random walk only


@dataclass(frozen=True)
class EvaderSpec(Checked):
    speed_m_per_step: float | None = field(default=None, metadata=bounds(0, 1000, lo_open=True))  # None: unbounded
    simulated: tuple[SimulatedEvader, ...] = ()


@dataclass(frozen=True)
class FlightSpec(Checked):
    fidelity: Fidelity = "ideal"
    arena_scale: float = field(default=0.1, metadata=bounds(0, 10, lo_open=True))  # arena metres per map metre
    altitude_m: float = field(default=0.3, metadata=bounds(0.1, 50))  # arena metres, of drone 0
    altitude_step_m: float = field(default=0.0, metadata=bounds(0, 10))  # drone i flies at altitude_m + i x this
    # walls taller than the flight are solid obstacles (a touch is a crash); lower ones are a mock-up
    # arena's markers the drones fly over (the 2D world still treats them as blocking sight)
    wall_height_m: float = field(default=0.5, metadata=bounds(0.01, 50))
    speed_mps: float = field(default=0.5, metadata=bounds(0.05, 15))
    accel_mps2: float = field(default=1.0, metadata=bounds(0.1, 20))
    acceptance_radius_m: float = field(default=0.05, metadata=bounds(0.005, 5))
    step_timeout_s: float = field(default=20.0, metadata=bounds(1, 600))  # simulated seconds per decision step
    controller: ControllerKind = "pid"
    gains: str | None = None  # a gains YAML; None: controllers/<airframe>_<controller>.yaml
    floor: FloorTexture = "noise"  # floor texture (low: flow drops out)
    gust_std_mps: float = field(default=0.0, metadata=bounds(0, 20))
    drag: bool = False
    ground_effect: bool = False


@dataclass(frozen=True)
class SensorsSpec(Checked):
    noise: NoisePreset = "full"
    drift: bool = True  # flow scale error and IMU biases (off: white noise at most)
    flow: FlowMode = "analytic"
    # the estimator's attitude: complementary: the Crazyflie's complementary filter (gyro + accelerometer),
    # the default for the flown fidelities; true: the simulator's (controlled experiments); gyro: integrated
    # with no correction. Ideal and mujoco fidelities have no estimator and ignore it
    attitude: AttitudeMode = "complementary"
    # an absolute position fix (flown fidelities that fly on the estimate): none, or uwb, the Loco deck's
    # two-way ranging to fixed anchors (sim/uwb.py), fused beside the flow (odometry.py: FLOW_DRIFT_WEIGHT)
    position_fix: PositionFix = "none"
    uwb_sigma_m: float = field(default=0.10, metadata=bounds(0, 10))  # a reading's error std, metres
    uwb_ekf_sigma_m: float = field(default=0.25, metadata=bounds(0, 10, lo_open=True))  # the std the EKF is told
    uwb_rate_hz: float = field(default=100.0, metadata=bounds(0, 1000, lo_open=True))  # readings/s, all anchors
    # anchor positions, arena metres [x, y, z]; empty: the 8 corners of the map's box, 0.1 m and 2.0 m high
    uwb_anchors: tuple[tuple[float, float, float], ...] = ()


@dataclass(frozen=True)
class SensingSpec(Checked):
    # nominal: a cell is cleared when the believed position's footprint covers it; conservative: each
    # agent's footprint is shrunk by k_sigma x its own position uncertainty (the EKF's) before it clears
    # or guards anything, so a believed-cleared cell is truly cleared while the true position lies within
    # that bound (the summary counts how often it does not: k_sigma_bound_failures)
    clearing: Literal["nominal", "conservative"] = "nominal"
    k_sigma: float = field(default=3.0, metadata=bounds(0, 100))
    # the sigma (DroneOdometry.horizontal_sigma): ekf, the filter's covariance alone; ekf+scale, combined with
    # the flow's scale sigma x the distance from take-off (the EKF has no scale state); ekf+drift, also the
    # heading drift of an estimated attitude x that distance. The default stays ekf+scale, the mode the
    # README's demo campaign measured; ekf+drift is not yet measured over a campaign
    sigma: SigmaMode = "ekf+scale"


@dataclass(frozen=True)
class VehiclesSpec(Checked):
    kind: Literal["simulated", "real"] = "simulated"
    model: VehicleModel = "kinematic"  # simulated MAVLink vehicles
    endpoints: tuple[str, ...] = ()  # real vehicles: one MAVLink endpoint per agent (udpin:..., tcp:...)
    port_base: int = field(default=14540, metadata=bounds(1024, 65000))
    gcs_port: int | None = field(default=None, metadata=bounds(1024, 65535))
    signing_key: str | None = None  # hex key for MAVLink 2 signing
    mode: HandoffMode = "offboard"
    dry_run: bool = False  # check the plan against the safety limits; fly nothing
    safety_margin_m: float = field(default=0.1, metadata=bounds(0, 10))
    alt_min_m: float = field(default=0.1, metadata=bounds(0, 100))
    alt_max_m: float = field(default=2.0, metadata=bounds(0, 500))
    # where the vehicles stand, measured at connection (viper_sim/mavlink/align.py): starts (each on its start,
    # within align_tolerance_m), vehicles (the team starts where they stand), origin (a motion-capture frame)
    align: AlignMethod = "starts"
    align_tolerance_m: float = field(default=0.3, metadata=bounds(0, 100, lo_open=True))  # arena metres
    geodetic_origin: tuple[float, float, float] | None = None  # lat, lon, alt of arena (0, 0, 0); None: PX4 SITL's
    origin_xy: tuple[float, float] | None = None  # align origin: the capture frame's origin, map metres
    origin_heading_deg: float = field(default=0.0, metadata=bounds(-360, 360))  # its north, clockwise from the map's
    land_timeout_s: float = field(default=30.0, metadata=bounds(1, 600))  # still armed after this: land_failed
    autopilot: VehicleAutopilot = "px4"  # what simulated vehicles present themselves as


@dataclass(frozen=True)
class LimitsSpec(Checked):
    max_length_m: float | None = field(default=None, metadata=bounds(0, 1e6, lo_open=True))  # None: 1000 m (3000 m)
    max_steps: int = field(default=128, metadata=bounds(1, 100_000))
    wall_time_s: float | None = field(default=None, metadata=bounds(0, 1e6, lo_open=True))


@dataclass(frozen=True)
class OutputsSpec(Checked):
    dir: str = "out/mission"
    plots: bool = True
    gif_2d: bool = True
    video_3d: bool = True  # flight fidelities only
    video_frames: int = field(default=40, metadata=bounds(2, 400))
    video_size: tuple[int, int] = field(default=(320, 240), metadata=bounds(32, 1920))


@dataclass(frozen=True)
class MissionSpec(Checked):
    name: str = "mission"
    description: str = ""
    seed: int = field(default=0, metadata=bounds(0, 2**31 - 1))
    map: MapSpec = field(default_factory=MapSpec)
    team: TeamSpec = field(default_factory=TeamSpec)
    evader: EvaderSpec = field(default_factory=EvaderSpec)
    # a planner spec: durham | greedy | random | search[:...] | policy:PATH | policy:recommended | policy-sampled:PATH
    planner: str = "durham"
    flight: FlightSpec = field(default_factory=FlightSpec)
    sensors: SensorsSpec = field(default_factory=SensorsSpec)
    sensing: SensingSpec = field(default_factory=SensingSpec)
    vehicles: VehiclesSpec = field(default_factory=VehiclesSpec)
    failures: tuple[AgentFailure, ...] = ()
    limits: LimitsSpec = field(default_factory=LimitsSpec)
    outputs: OutputsSpec = field(default_factory=OutputsSpec)


# ----------------------------------------------------------------------------- loading


def load_mission(path: str | Path, overrides: dict | None = None) -> MissionSpec:
    """Read and validate a mission file; ``overrides`` maps dotted fields to values (``--set``)."""
    path = Path(path)
    spec = from_dict(MissionSpec, read_yaml_mapping(path, "mission"), path.name)
    return apply_overrides(spec, overrides or {}, path.name)


def apply_overrides(spec: MissionSpec, overrides: dict, where: str = "mission") -> MissionSpec:
    for key, value in overrides.items():
        try:
            spec = replace_path(spec, key, value)
        except ConfigError as exc:
            msg = str(exc)
            msg = msg.removeprefix("config.").removeprefix("config: ")
            raise ConfigError(f"{where}: --set {key}={value!r}: {msg}") from None
    return spec


def parse_option_value(raw: str, option: str = "--set"):
    """One command-line value read as YAML (``3``, ``true``, ``[1, 2]``, ``null``); a word YAML 1.1
    reads as a boolean (``off``) still sets a choice of that name (``typed_config``: sensors.noise=off)."""
    import yaml

    try:
        return yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        raise ConfigError(f"{option} {raw!r}: the value is not valid YAML.") from None


# ----------------------------------------------------------------------------- cross-field rules


@dataclass
class CheckedMission:
    """A mission whose files exist and whose rules across fields hold; what the runner needs resolved."""

    spec: MissionSpec
    occ: object  # OccupancyMap
    start_nodes: np.ndarray | None  # lattice node ids, or None: drawn by the world
    planner: PlannerChoice  # resolved once: its .planner is the mission's, .spec names it
    gains: object | None  # the flight.gains file's gain set, loaded and checked (None: the shipped gains)
    base_dir: Path


def resolve_file(name: str, base_dir: Path) -> Path:
    """A relative path is looked up in the current folder first, then beside the mission file."""
    p = Path(name).expanduser()
    if p.is_absolute() or p.exists():
        return p
    beside = base_dir / p
    return beside if beside.exists() else p


def load_mission_map(spec: MissionSpec, base_dir: Path, where: str = "mission"):
    if spec.map.file is None:
        if spec.map.tiles % 2:
            raise ConfigError(f"{where}: map.tiles = {spec.map.tiles} must be even (5 m tiles on a 0.4 m grid).")
        try:
            return generate_dungeon(spec.map.seed, tiles=spec.map.tiles, islands=spec.map.islands)
        except (ConfigError, MapError) as exc:
            raise ConfigError(f"{where}: map (seed {spec.map.seed}, tiles {spec.map.tiles}, islands "
                              f"{spec.map.islands}): {exc}") from None

    path = resolve_file(spec.map.file, base_dir)
    if not path.is_file():
        raise ConfigError(f"{where}: map.file {spec.map.file!r} does not exist (looked in the current folder "
                          f"and {base_dir}).")
    try:
        return load_map(path)
    except MapError as exc:
        raise ConfigError(f"{where}: map.file {spec.map.file!r}: {exc}") from None


def check_mission(spec: MissionSpec, base_dir: str | Path = ".", where: str = "mission") -> CheckedMission:
    """Every rule that needs more than one field or a file; raises one ConfigError naming the field and value."""
    base_dir = Path(base_dir)
    n = spec.team.size
    occ = load_mission_map(spec, base_dir, where)
    for k, f in enumerate(spec.failures):
        if f.agent >= n:
            raise ConfigError(f"{where}: failures[{k}].agent = {f.agent} is not an agent of a team of {n} "
                              f"(0..{n - 1}).")
        if f.at_step is None and f.at_cleared is None and f.at_explored is None:
            raise ConfigError(f"{where}: failures[{k}] needs at_step, at_cleared or at_explored.")
    start_nodes = None
    if spec.team.starts is not None:
        start_nodes = _start_nodes(spec, occ, where)
    planner = _check_planner(spec.planner, base_dir, where)
    fl = spec.flight
    gains = None
    if fl.fidelity in FLIGHT_FIDELITIES:
        top = fl.altitude_m + (n - 1) * fl.altitude_step_m
        if top > 3.5 and spec.flight.fidelity == "mujoco+flow":
            raise ConfigError(f"{where}: flight.altitude_m + (team.size - 1) x flight.altitude_step_m = {top:g} m is "
                              "above the 3.5 m the rangefinder of the flow fidelity can measure.")
        if fl.gains is not None:
            gains_file = resolve_file(fl.gains, base_dir)
            if not gains_file.is_file():
                raise ConfigError(f"{where}: flight.gains {fl.gains!r} does not exist.")
            gains = load_gains(gains_file)
            if gains.airframe != spec.team.airframe or gains.controller != fl.controller:
                raise ConfigError(f"{where}: flight.gains {fl.gains!r} is for {gains.airframe}/{gains.controller}, "
                                  f"not team.airframe {spec.team.airframe} with flight.controller {fl.controller}.")
    if spec.sensors.uwb_anchors and spec.sensors.position_fix != "uwb":
        raise ConfigError(f"{where}: sensors.uwb_anchors are given but sensors.position_fix is "
                          f"{spec.sensors.position_fix!r}; set position_fix: uwb to use them, or drop the anchors.")
    if spec.sensors.uwb_anchors:
        try:
            check_anchors(spec.sensors.uwb_anchors, "sensors.uwb_anchors")
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None
    if fl.fidelity == "mavlink":
        check_mavlink(spec, where)
    return CheckedMission(spec, occ, start_nodes, planner, gains, base_dir)


def _start_nodes(spec: MissionSpec, occ, where: str) -> np.ndarray:
    starts = spec.team.starts
    n = spec.team.size
    if len(starts) != n:
        raise ConfigError(f"{where}: team.starts has {len(starts)} positions but team.size is {n}.")
    layout = World(occ, WorldConfig(n_agents=n)).layout
    valid = np.flatnonzero(layout.valid)
    nodes = []
    for k, xy in enumerate(starts):
        rc = occ.world_to_cell(np.asarray(xy, float))
        r, c = int(rc[0]), int(rc[1])
        if not (0 <= r < occ.rows and 0 <= c < occ.cols):
            raise ConfigError(f"{where}: team.starts[{k}] = {list(xy)} lies outside the map ({occ.size_m[0]:g} x "
                              f"{occ.size_m[1]:g} m from its origin {list(occ.origin)}).")
        if not occ.free[r, c]:
            raise ConfigError(f"{where}: team.starts[{k}] = {list(xy)} lies in a wall of map {occ.name}; "
                              "expected free space.")
        d = np.linalg.norm(layout.xy[valid] - np.asarray(xy, float)[None, :], axis=1)
        nodes.append(int(valid[int(np.argmin(d))]))
    if len(set(nodes)) != n:
        raise ConfigError(f"{where}: team.starts {[list(s) for s in starts]} snap to the same viewpoint node; "
                          f"keep starts at least {layout.step * occ.cell_size:g} m apart.")
    return np.asarray(nodes, dtype=np.int64)


def _check_planner(name: str, base_dir: Path, where: str) -> PlannerChoice:
    """The planner spec resolved once by the registry (a policy path looked up beside the mission file too,
    the planner built: a bad argument or a missing checkpoint is an error now, not mid-mission)."""
    try:
        return resolve_planner(name, base_dir)
    except ViperError as exc:
        raise ConfigError(f"{where}: planner {name!r}: {exc}") from None


def mission_to_dict(spec: MissionSpec) -> dict:
    return to_dict(spec)
