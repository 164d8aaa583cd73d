"""One config style: configs built in code are checked on construction (typed_config.Checked), each set of
allowed values is defined once and the CLI offers it, SAC's knobs are one definition, and library errors
name the value while the command line names the flag."""

from __future__ import annotations

import dataclasses
import typing

import pytest

from viper_sim.cli import build_parser, main
from viper_sim.control.gains import PidRate
from viper_sim.errors import ConfigError
from viper_sim.estimation.ekf import EkfConfig
from viper_sim.estimation.flow_sensor import FlowDeckSpec, FlowNoise
from viper_sim.estimation.odometry import SensorSuite
from viper_sim.estimation.sensor_modes import ATTITUDE_MODES, FLOW_MODES, NOISE_PRESETS
from viper_sim.evaluation.harness import EvalSettings, parse_speed
from viper_sim.evaluation.map_sources import resolve_maps
from viper_sim.learning.config import (
    CheckpointConfig,
    CurriculumStage,
    ImitationConfig,
    LoggingConfig,
    MapsConfig,
    RolloutConfig,
    SacSection,
    TrainConfig,
    ValidationConfig,
)
from viper_sim.learning.sac import SACConfig, SACKnobs
from viper_sim.mavlink import align, handoff
from viper_sim.mavlink.ardupilot_bridge import ArduPilotBridgeConfig
from viper_sim.mavlink.betaflight_bridge import BetaflightBridgeConfig
from viper_sim.mavlink.betaflight_pilot import RcPositionGains
from viper_sim.mavlink.choices import ALIGN_METHODS, HANDOFF_MODES, HIL_AUTOPILOTS, VEHICLE_AUTOPILOTS, VEHICLE_MODELS
from viper_sim.mavlink.hil_motors import AUTOPILOTS as MOTOR_MAP_AUTOPILOTS
from viper_sim.mavlink.hil_sensors import HilSensorConfig
from viper_sim.mavlink.px4_bridge import Px4BridgeConfig
from viper_sim.mavlink.safety import SafetyLimits
from viper_sim.mavlink.vehicle import AUTOPILOTS as FLEET_AUTOPILOTS
from viper_sim.mavlink.vehicle import MODELS as FLEET_MODELS
from viper_sim.missions.spec import SensorsSpec, TeamSpec, VehiclesSpec
from viper_sim.planners import choices as planner_choices
from viper_sim.planners.policy_net import ATTENTION_FORMS, PolicyNetConfig
from viper_sim.planners.search import SHIPPED, SearchSettings
from viper_sim.pursuit.config import AgentFailure
from viper_sim.sim.airframe import AIRFRAMES
from viper_sim.sim.imu import ImuNoise
from viper_sim.sim.multirotor import PhysicsOptions, Randomisation
from viper_sim.sim.rangefinder import RangeNoise


@pytest.mark.parametrize("build, message", [
    (lambda: ImuNoise(gyro_density=-1.0), "IMU noise gyro_density must be >= 0, got -1.0."),
    (lambda: ImuNoise(accel_bias_walk=float("nan")), "IMU noise accel_bias_walk must be a finite number"),
    (lambda: FlowNoise(outlier_prob=1.5), "flow noise outlier_prob must be in [0, 1], got 1.5."),
    (lambda: FlowNoise(min_quality=0.8, good_quality=0.5), "good_quality=0.5 must be >= min_quality=0.8"),
    (lambda: SensorSuite(flow_mode="sonar"), "sensor suite flow_mode must be one of 'analytic', 'rendered'"),
    (lambda: SensorSuite(attitude="magnetometer"), "sensor suite attitude must be one of 'true', 'gyro'"),
    (lambda: EkfConfig(gate_prob=1.0), "EKF gate_prob must be in (0.5, 1), got 1.0."),
    (lambda: SACConfig(gamma=1.5), "SAC gamma must be in [0, 1], got 1.5."),
    (lambda: SACConfig(attention="sparse"), "SAC attention must be one of 'gather', 'dense', 'auto'"),
    (lambda: RangeNoise(max_range=0.0), "rangefinder max_range must be > 0, got 0.0."),
    (lambda: RangeNoise(d_a=4.0, d_b=4.0), "rangefinder d_a and d_b must differ, both are 4.0."),
    (lambda: PhysicsOptions(gust_tau=0.0), "physics gust_tau must be > 0, got 0.0."),
    (lambda: PhysicsOptions(drag_per_kg=(0.3, -0.1, 0.3)), "physics drag_per_kg must be >= 0, got -0.1."),
    (lambda: Randomisation(mass_pct=100.0), "randomisation mass_pct must be in [0, 100), got 100.0."),
    (lambda: FlowDeckSpec(npix=0), "flow deck npix must be >= 1, got 0."),
    (lambda: FlowNoise(good_quality=1.5), "flow noise good_quality must be in [0, 1], got 1.5."),
    (lambda: PidRate(kp=(1.0, -1.0, 1.0), ki=(0, 0, 0), kd=(0, 0, 0), i_limit=(0, 0, 0)),
     "PidRate kp must be in [0, 1e+09], got -1.0."),
    (lambda: PolicyNetConfig(n_heads=0), "network n_heads must be in [1, 64], got 0."),
    (lambda: PolicyNetConfig(attention="sparse"), "network attention must be one of 'gather', 'dense', 'auto'"),
    (lambda: EvalSettings(max_steps=0), "evaluation max_steps must be >= 1, got 0."),
    (lambda: AgentFailure(agent=-1), "agent failure agent must be in [0, 63], got -1."),
    (lambda: SafetyLimits(margin_m=-1.0), "safety margin_m must be in [0, 100], got -1.0."),
    (lambda: HilSensorConfig(gps_rate_hz=0.5), "hil sensors gps_rate_hz must be in [1, 50], got 0.5."),
    (lambda: HilSensorConfig(noise="loud"), "hil sensors noise must be one of 'full', 'white', 'off'; got 'loud'."),
    (lambda: HilSensorConfig(mag_field_ned=(0.2, 0.0)), "hil sensors mag_field_ned must be 3 numbers"),
    (lambda: Px4BridgeConfig(late_timeout_s=0.0), "px4 bridge late_timeout_s must be in (0, 60], got 0.0."),
    (lambda: ArduPilotBridgeConfig(port_base=0), "ardupilot bridge port_base must be in [1, 65000], got 0."),
    (lambda: BetaflightBridgeConfig(step_s=0.1), "betaflight bridge step_s must be in [0.0001, 0.01], got 0.1."),
    (lambda: BetaflightBridgeConfig(rc_period_s=0.0), "betaflight bridge rc_period_s must be in [0.0001, 1]"),
    (lambda: RcPositionGains(kp_xy=-1.0), "RC position gains kp_xy must be >= 0, got -1.0."),
    (lambda: RcPositionGains(max_tilt_deg=40.0), "max_tilt_deg 40.0 must stay below angle_limit_deg 30.0."),
    (lambda: TeamSpec(size=0), "TeamSpec size must be in [1, 16], got 0."),
    (lambda: VehiclesSpec(model="gazebo"), "VehiclesSpec model must be one of 'kinematic', 'mujoco'; got 'gazebo'."),
    (lambda: ImitationConfig(beta_end=1.5), "imitation beta_end must be in [0, 1], got 1.5."),
    (lambda: CurriculumStage(tiles=(4,)), "curriculum stage tiles must be in [8, 200], got 4."),
    (lambda: CurriculumStage(maps="png"), "curriculum stage maps must be one of 'generated', 'viper'; got 'png'."),
    (lambda: RolloutConfig(episodes_per_round=0), "rollout episodes_per_round must be in [1, 100000], got 0."),
    (lambda: ValidationConfig(n_agents=(4, 0)), "validation n_agents must be in [1, 64], got 0."),
    (lambda: CheckpointConfig(every_seconds=float("inf")), "checkpoint every_seconds must be a finite number"),
    (lambda: TrainConfig(torch_threads=0), "training config torch_threads must be in [1, 256], got 0."),
    (lambda: TrainConfig(train_attention="fast"),
     "training config train_attention must be one of 'gather', 'dense', 'auto'; got 'fast'."),
    (lambda: SearchSettings(depth=0), "search depth must be in [1, 16], got 0."),
    (lambda: SearchSettings(beam=2.5), "search beam must be an integer in [1, 16], got 2.5."),
    (lambda: SearchSettings(pull_per_metre="far"), "search pull_per_metre must be a number in [0, 1000), got 'far'."),
    (lambda: SearchSettings(explore=1000.0), "search explore must be in [0, 1000), got 1000.0."),
])
def test_a_config_built_in_code_is_checked_on_construction(build, message):
    with pytest.raises(ConfigError) as exc:
        build()
    assert message in str(exc.value)


def test_defaults_and_presets_pass_their_own_checks():
    for name in NOISE_PRESETS:
        for flow in FLOW_MODES:
            for attitude in ATTITUDE_MODES:
                assert SensorSuite.preset(name, flow_mode=flow, attitude=attitude).flow_mode == flow
    assert EkfConfig().gate_prob == 0.999 and SACConfig().gamma == 1.0
    for cls in (RangeNoise, PhysicsOptions, Randomisation, FlowDeckSpec, EvalSettings, SafetyLimits, HilSensorConfig,
                Px4BridgeConfig, ArduPilotBridgeConfig, BetaflightBridgeConfig, RcPositionGains, PolicyNetConfig,
                MapsConfig, CurriculumStage, ImitationConfig, RolloutConfig, ValidationConfig, CheckpointConfig,
                LoggingConfig, TrainConfig, SearchSettings):
        assert dataclasses.is_dataclass(cls()) and cls.__dataclass_params__.frozen
    assert RangeNoise.off().enabled is False and FlowNoise.off().good_quality == 0.0
    assert HilSensorConfig(gps=False, noise="white").noise == "white"
    assert SHIPPED["search-fast"].explore == 1.0 and SearchSettings(pull_per_metre=0).pull_per_metre == 0


def test_each_mission_and_vehicle_choice_is_defined_once_and_offered_by_the_cli():
    team, vehicles = typing.get_type_hints(TeamSpec), typing.get_type_hints(VehiclesSpec)
    assert typing.get_args(team["airframe"]) == AIRFRAMES == ("crazyflie2", "x500", "whoop75")
    assert typing.get_args(vehicles["model"]) == VEHICLE_MODELS == FLEET_MODELS == ("kinematic", "mujoco")
    assert typing.get_args(vehicles["autopilot"]) == VEHICLE_AUTOPILOTS == FLEET_AUTOPILOTS == ("px4", "ardupilot")
    assert typing.get_args(vehicles["align"]) == ALIGN_METHODS == ("starts", "vehicles", "origin")
    assert typing.get_args(vehicles["mode"]) == HANDOFF_MODES == ("offboard", "mission")
    assert HIL_AUTOPILOTS == MOTOR_MAP_AUTOPILOTS == ("px4", "ardupilot", "betaflight")
    assert align.ALIGN_METHODS is ALIGN_METHODS and handoff.MODES is HANDOFF_MODES
    commands = next(a for a in build_parser()._actions if a.dest == "command").choices
    vehicle = {a.dest: a for a in commands["vehicle"]._actions}
    assert tuple(vehicle["model"].choices) == VEHICLE_MODELS
    assert tuple(vehicle["autopilot"].choices) == VEHICLE_AUTOPILOTS
    assert tuple(vehicle["airframe"].choices) == AIRFRAMES
    hil = {a.dest: a for a in commands["hil"]._actions}
    assert tuple(hil["autopilot"].choices) == HIL_AUTOPILOTS
    assert tuple(hil["airframe"].choices) == AIRFRAMES


def test_the_attention_forms_are_defined_once_and_offered_by_ship_policy():
    assert ATTENTION_FORMS is planner_choices.ATTENTION_FORMS == ("gather", "dense", "auto")
    for cls, name in ((PolicyNetConfig, "attention"), (SACConfig, "attention"), (TrainConfig, "train_attention")):
        assert typing.get_args(typing.get_type_hints(cls)[name]) == ATTENTION_FORMS
    commands = next(a for a in build_parser()._actions if a.dest == "command").choices
    ship = {a.dest: a for a in commands["ship-policy"]._actions}
    assert tuple(ship["attention"].choices) == ATTENTION_FORMS


def test_each_set_of_sensing_values_is_defined_once_and_offered_by_the_cli():
    hints = typing.get_type_hints(SensorsSpec)
    assert typing.get_args(hints["noise"]) == NOISE_PRESETS == ("full", "white", "off")
    assert typing.get_args(hints["flow"]) == FLOW_MODES
    assert set(typing.get_args(hints["attitude"])) == set(ATTITUDE_MODES)
    parser = build_parser()
    commands = next(a for a in parser._actions if a.dest == "command").choices
    options = {a.dest: a for a in commands["odometry"]._actions}
    assert tuple(options["noise"].choices) == NOISE_PRESETS
    assert tuple(options["flow"].choices) == FLOW_MODES
    assert tuple(options["attitude"].choices) == ATTITUDE_MODES
    hil = {a.dest: a for a in commands["hil"]._actions}
    assert tuple(hil["noise"].choices) == NOISE_PRESETS


def test_sac_knobs_are_one_definition():
    knobs = {f.name: f for f in dataclasses.fields(SACKnobs)}
    for cls in (SACConfig, SacSection):
        fields = {f.name: f for f in dataclasses.fields(cls)}
        for name, f in knobs.items():
            assert fields[name].default == f.default and fields[name].metadata == f.metadata
    assert "episodes" in {f.name for f in dataclasses.fields(SacSection)}
    assert "lr_bc" not in {f.name for f in dataclasses.fields(SacSection)}


def test_library_errors_name_the_value_and_the_cli_names_the_flag(tmp_path, capsys):
    missing = tmp_path / "nosuch"
    with pytest.raises(ConfigError, match=f"^maps {missing}: no such folder or map file"):
        resolve_maps(str(missing))
    with pytest.raises(ConfigError, match="^map range '9-1': expected FIRST-LAST"):
        resolve_maps(str(tmp_path), map_range="9-1")
    assert main(["eval", "--maps", str(missing), "--out", str(tmp_path / "o")]) == 2
    assert f"--maps {missing}: no such folder or map file" in capsys.readouterr().err
    assert main(["eval", "--maps", str(tmp_path), "--map-range", "9-1", "--out", str(tmp_path / "o")]) == 2
    assert "--map-range '9-1': expected FIRST-LAST" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="^speed 'warp': expected 'unbounded' or 'bounded:V'"):
        parse_speed("warp")
    assert main(["eval", "--maps", str(tmp_path), "--speed", "warp", "--out", str(tmp_path / "o")]) == 2
    assert "--speed 'warp': expected 'unbounded' or 'bounded:V'" in capsys.readouterr().err
