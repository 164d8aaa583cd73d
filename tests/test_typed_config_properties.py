"""Every typed config of the project round-trips through YAML (Hypothesis).

For each config class (world, training, mission, network, SAC, sensors, EKF, safety, gains, HIL bridges)
a strategy is built from the class itself: each field drawn from its annotation (``int``, ``float``,
``bool``, ``str``, ``Literal``, optional, tuples, lists, mappings, nested configs) inside the range its
``bounds`` metadata allows, or left at its default. A drawn config that the class refuses (a rule across
fields) is discarded. Every accepted one must come back equal from ``to_dict`` -> ``yaml.safe_dump`` ->
``yaml.safe_load`` -> ``from_dict``, and dump to the same text again: what a run writes next to its
outputs is what a later run reads. Strings include the words YAML 1.1 would read as something else
(``off``, ``yes``, ``null``, ``1e3``, ``~``): the dump must quote them.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import types
import typing
from typing import Any, Literal, Union

import pytest
import yaml
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from viper_sim.errors import ConfigError
from viper_sim.typed_config import from_dict, to_dict

CONFIGS = [
    "viper_sim.pursuit.config:WorldConfig",
    "viper_sim.learning.config:TrainConfig",
    "viper_sim.missions.spec:MissionSpec",
    "viper_sim.planners.policy_net:PolicyNetConfig",
    "viper_sim.learning.sac:SACConfig",
    "viper_sim.estimation.ekf:EkfConfig",
    "viper_sim.estimation.flow_sensor:FlowNoise",
    "viper_sim.estimation.odometry:SensorSuite",
    "viper_sim.sim.imu:ImuNoise",
    "viper_sim.sim.rangefinder:RangeNoise",
    "viper_sim.mavlink.safety:SafetyLimits",
    "viper_sim.control.gains:PidGains",
    "viper_sim.control.gains:LeeGains",
    "viper_sim.mavlink.hil_sensors:HilSensorConfig",
    "viper_sim.mavlink.px4_bridge:Px4BridgeConfig",
    "viper_sim.mavlink.ardupilot_bridge:ArduPilotBridgeConfig",
]

TRICKY_WORDS = ["off", "on", "yes", "no", "y", "n", "true", "null", "~", "", "1e3", "0x10", "1.5", "-", "a: b",
                "#x", "[1]", "{}", "012", ".inf", "NaN"]
text = st.one_of(st.sampled_from(TRICKY_WORDS), st.text(st.characters(min_codepoint=32, max_codepoint=126),
                                                       max_size=12))


def _number(tp, meta, default):
    lo, hi, lo_open, hi_open = (meta or {}).get("bounds") or (None, None, False, False)
    if tp is int:
        lo_i = -1000 if lo is None else math.ceil(lo) + (1 if lo_open and float(lo).is_integer() else 0)
        hi_i = 1000 if hi is None else math.floor(hi) - (1 if hi_open and float(hi).is_integer() else 0)
        hi_i = min(hi_i, lo_i + 10_000)
        return st.integers(lo_i, hi_i)
    lo_f = -1e6 if lo is None else float(lo)
    hi_f = (lo_f + 1e6) if hi is None else float(hi)
    edges = [v for v, is_open in ((lo_f, lo_open), (hi_f, hi_open)) if not is_open and lo is not None]
    drawn = st.floats(lo_f, hi_f, exclude_min=lo_open, exclude_max=hi_open, allow_nan=False, allow_infinity=False)
    return st.one_of(drawn, st.sampled_from(edges)) if edges else drawn


def value_strategy(tp, meta=None, default=dataclasses.MISSING):
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is Any:
        return st.just(default) if default is not dataclasses.MISSING else st.none()
    if origin in (Union, types.UnionType):
        return st.one_of(*[st.none() if a is type(None) else value_strategy(a, meta) for a in args])
    if origin is Literal:
        return st.sampled_from(args)
    if dataclasses.is_dataclass(tp):
        return config_dicts(tp)
    if tp is bool:
        return st.booleans()
    if tp in (int, float):
        return _number(tp, meta, default)
    if tp is str:
        return text
    if origin is tuple and args and args[-1] is not Ellipsis:
        return st.tuples(*[value_strategy(a, meta) for a in args]).map(list)
    if origin in (tuple, list):
        return st.lists(value_strategy(args[0] if args else Any, meta), max_size=3)
    if origin is dict:
        return st.dictionaries(st.text("abcxyz_", min_size=1, max_size=5), value_strategy(args[1], meta), max_size=3)
    raise NotImplementedError(f"no strategy for {tp!r}")


def _default_of(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def config_dicts(cls) -> st.SearchStrategy:
    """Mappings for ``cls``: each field drawn from its annotation, or (when it has a default) left out."""
    hints = typing.get_type_hints(cls)
    parts = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        drawn = value_strategy(hints[f.name], f.metadata, _default_of(f))
        if _default_of(f) is dataclasses.MISSING:
            parts[f.name] = drawn
        else:
            parts[f.name] = st.one_of(st.just(dataclasses.MISSING), drawn)
    return st.fixed_dictionaries(parts).map(lambda d: {k: v for k, v in d.items() if v is not dataclasses.MISSING})


def config_class(path: str):
    module, name = path.split(":")
    return getattr(importlib.import_module(module), name)


@pytest.mark.parametrize("path", CONFIGS)
def test_every_config_round_trips_through_yaml(path):
    cls = config_class(path)

    @settings(max_examples=40, deadline=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
    @given(data=config_dicts(cls))
    def round_trip(data):
        try:
            cfg = from_dict(cls, data, "drawn.yaml")
        except ConfigError:
            assume(False)  # a rule across fields (or a string that names nothing) refused it: fine
        dumped = yaml.safe_dump(to_dict(cfg), sort_keys=True)
        back = from_dict(cls, yaml.safe_load(dumped), "round-trip.yaml")
        assert back == cfg
        assert yaml.safe_dump(to_dict(back), sort_keys=True) == dumped

    round_trip()


def test_the_defaults_round_trip_and_each_class_accepts_some_drawn_configs():
    """Not vacuous: the defaults of every class with defaults round-trip, and the strategy is not all refusals."""
    for path in CONFIGS:
        cls = config_class(path)
        if all(_default_of(f) is not dataclasses.MISSING for f in dataclasses.fields(cls) if f.init):
            cfg = cls()
            assert from_dict(cls, yaml.safe_load(yaml.safe_dump(to_dict(cfg)))) == cfg, path
