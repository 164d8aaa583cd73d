"""Every config is a typed, frozen dataclass tree built by typed_config.from_dict: the shipped
training configs and gain files load, and each bad value is one sentence naming the file and
the dotted field (issue 10, class 3)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from viper_sim.cli import main as cli_main
from viper_sim.control.config import CONTROLLERS_DIR, load_gains, make_controller
from viper_sim.control.gains import LeeGains, PidGains
from viper_sim.errors import ConfigError
from viper_sim.learning.config import TrainConfig, load_train_config, train_config_from_dict
from viper_sim.planners.policy_net import PolicyNetConfig
from viper_sim.pursuit import WorldConfig
from viper_sim.typed_config import to_dict

REPO = Path(__file__).resolve().parents[1]
SHIPPED_TRAIN = (sorted((REPO / "configs" / "train").glob("*.yaml"))
                 + sorted((REPO / "policies").glob("*/train_config.yaml")))

BASE = {
    "name": "tiny",
    "seed": 3,
    "network": {"embed_dim": 16, "n_layers": 1, "n_heads": 2, "ff_dim": 32},
    "curriculum": [{"until_episode": 10, "maps": "generated", "tiles": [8], "n_agents": [2, 3]}],
    "imitation": {"episodes": 2},
    "validation": {"maps": ["generated:5:8"], "n_agents": [2]},
}


def _write(tmp_path: Path, data, name: str = "train.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


def _with(section: str, key: str | None, value) -> dict:
    cfg = {k: (dict(v) if isinstance(v, dict) else v) for k, v in BASE.items()}
    if key is None:
        cfg[section] = value
    else:
        cfg[section] = dict(cfg.get(section, {}), **{key: value})
    return cfg


@pytest.mark.parametrize("path", SHIPPED_TRAIN, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_shipped_configs_train_below_3881_and_choose_checkpoints_on_3881_to_3900(path):
    cfg = load_train_config(path)
    for stage in cfg.curriculum:
        if stage.maps == "viper":
            assert stage.ids[1] <= 3880, stage
    for spec in cfg.validation.maps:
        kind, _, n = spec.partition(":")
        assert kind == "viper" and 3881 <= int(n) <= 3900, spec


@pytest.mark.parametrize("path", SHIPPED_TRAIN, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_shipped_training_configs_load(path):
    cfg = load_train_config(path)
    assert isinstance(cfg, TrainConfig) and isinstance(cfg.network, PolicyNetConfig)
    assert isinstance(cfg.world, WorldConfig)
    assert cfg.total_episodes == cfg.imitation.episodes + cfg.sac.episodes
    assert cfg.total_episodes > 0 or cfg.imitation.warm_start_updates > 0  # each config trains something
    raw = yaml.safe_load(path.read_text())
    assert cfg.network.embed_dim == raw["network"]["embed_dim"] and cfg.seed == raw["seed"]


def test_defaults_match_the_documented_training_defaults(tmp_path):
    cfg = load_train_config(_write(tmp_path, {}))
    assert (cfg.network.embed_dim, cfg.network.n_layers, cfg.network.ff_dim) == (64, 4, 256)
    assert (cfg.critic_network.embed_dim, cfg.critic_network.n_layers) == (64, 3)
    # a partial group keeps the group's training defaults, not the paper-size class defaults
    cfg = load_train_config(_write(tmp_path, {"network": {"n_layers": 2}}))
    assert (cfg.network.embed_dim, cfg.network.n_layers, cfg.network.ff_dim) == (64, 2, 256)
    assert cfg.curriculum[0].n_agents == (4, 4) and cfg.rollout.episodes_per_round == 2


def test_the_stored_config_is_plain_data_and_round_trips(tmp_path):
    cfg = load_train_config(_write(tmp_path, BASE))
    plain = to_dict(cfg)

    def plain_only(x):
        if isinstance(x, dict):
            return all(isinstance(k, str) and plain_only(v) for k, v in x.items())
        if isinstance(x, list):
            return all(plain_only(v) for v in x)
        return x is None or isinstance(x, (bool, int, float, str))

    assert plain_only(plain)  # a checkpoint holding it stays loadable with weights_only=True
    assert train_config_from_dict(plain) == cfg


def test_paths_resolve_from_the_config_folder_when_they_exist_there(tmp_path):
    (tmp_path / "maps").mkdir()
    cfg = load_train_config(_write(tmp_path, _with("maps", "viper_dir", "maps")))
    assert cfg.maps.viper_dir == str(tmp_path / "maps")
    cfg = load_train_config(_write(tmp_path, _with("maps", "viper_dir", "nowhere")))
    assert cfg.maps.viper_dir == "nowhere"  # not found either way: kept as given (relative to the cwd)


# The examples, each with the sentence (or its start) it must give.
BAD_TRAIN = [
    (_with("imitation", "episodes", "ten"), "train.yaml: imitation.episodes must be an integer, got 'ten'."),
    (_with("network", "n_heads", 0), "train.yaml: network.n_heads must be in [1, 64], got 0."),
    (_with("network", "embed_dim", "big"), "train.yaml: network.embed_dim must be an integer, got 'big'."),
    (_with("curriculum", None, [5]), "train.yaml: curriculum[0] must be a mapping of settings, got 5."),
    (_with("curriculum", None, [{"n_agents": 3}]), "train.yaml: curriculum[0].n_agents must be a list, got 3."),
    (_with("validation", "maps", 5), "train.yaml: validation.maps must be a list, got 5."),
    (_with("seed", None, "abc"), "train.yaml: seed must be an integer, got 'abc'."),
    (_with("checkpoint", "every_seconds", "soon"),
     "train.yaml: checkpoint.every_seconds must be a number, got 'soon'."),
    (_with("rollout", "num_workers", "two"), "train.yaml: rollout.num_workers must be an integer, got 'two'."),
    (_with("sac", "gamma", float("nan")), "train.yaml: sac.gamma must be a finite number, got nan."),
    (_with("sac", "batch_size", 0), "train.yaml: sac.batch_size must be in [1, 65536], got 0."),
    (_with("network", "embed_dim", 31), "train.yaml: network: embed_dim (31) must be divisible by n_heads (2)."),
    (_with("world", "max_steps", -1), "train.yaml: world.max_steps must be in [1, 100000], got -1."),
    (_with("world", "sensor_rnage", 5), "train.yaml: world.sensor_rnage is not a known setting"),
    (_with("curriculum", None, [{"maps": "viper", "ids": [3800, 4000]}]),
     "train.yaml: curriculum[0].ids must be in [1, 3900]"),
    (_with("curriculum", None, [{"tiles": [9]}]), "train.yaml: curriculum[0]: tiles must be a non-empty list of even"),
    (_with("curriculum", None, [{"maps": "viper"}]),
     "train.yaml: curriculum[0] uses ViPER maps but maps.viper_dir is not set."),
    (_with("curriculum", None, []), "train.yaml: curriculum must be a non-empty list of stages."),
    (_with("validation", "maps", ["viper:3950"]), "train.yaml: validation: map viper:3950 is in the held-out test set"),
    (dict(_with("curriculum", None, [{"maps": "viper", "ids": [1, 3880]}]), maps={"viper_dir": "m"},
          validation={"maps": ["viper:3890", "viper:12"]}),
     "train.yaml: validation.maps[1] viper:12 is also a training map (curriculum[0] ids 1..3880)"),
    (_with("imitation", "warm_start_updates", 5), "train.yaml: imitation: warm_start_updates is 5 but warm_start_from"),
    (_with("train_attention", None, "fast"), "train.yaml: train_attention must be one of 'gather', 'dense', 'auto'"),
]


@pytest.mark.parametrize("data, message", BAD_TRAIN, ids=[m.split(": ", 1)[1][:40] for _, m in BAD_TRAIN])
def test_bad_training_config_is_one_sentence_naming_file_and_field(tmp_path, data, message):
    p = _write(tmp_path, data)
    with pytest.raises(ConfigError) as e:
        load_train_config(p)
    text = str(e.value)
    assert text.startswith(str(p.parent / message)), text
    assert "\n" not in text


@pytest.mark.parametrize("content, word", [
    (b"\x80\x81\xfe\xff\x00garbage", "not a text file"),
    (b"\x00\x01\x02", "not valid YAML"),
    (b"imitation: {episodes: [1,\n", "not valid YAML"),
    (b"- just\n- a list\n", "expected a mapping"),
])
def test_binary_or_broken_training_yaml(tmp_path, content, word):
    p = tmp_path / "train.yaml"
    p.write_bytes(content)
    with pytest.raises(ConfigError, match=word) as e:
        load_train_config(p)
    assert str(p) in str(e.value)


def test_cli_train_refuses_a_bad_config_in_one_line_and_creates_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    p = _write(tmp_path, dict(_with("imitation", "episodes", "ten"), run_dir=str(tmp_path / "run")))
    assert cli_main(["train", "--config", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "imitation.episodes must be an integer, got 'ten'" in err
    assert "Traceback" not in err
    assert not (tmp_path / "run").exists()


# ----------------------------------------------------------------------------- gain files


def test_shipped_gain_files_are_dataclasses():
    for path in sorted(CONTROLLERS_DIR.glob("*.yaml")):
        g = load_gains(path)
        assert isinstance(g, PidGains if g.controller == "pid" else LeeGains)
        assert len(g.position.ki) == 3 and all(isinstance(v, float) for v in g.position.ki)


def _gain_file(tmp_path, mutate, name="crazyflie2_pid.yaml") -> Path:
    raw = yaml.safe_load((CONTROLLERS_DIR / name).read_text())
    mutate(raw)
    p = tmp_path / "gains.yaml"
    p.write_text(yaml.safe_dump(raw))
    return p


@pytest.mark.parametrize("mutate, message", [
    (lambda r: r["rate"].pop("kd"), "gains.yaml: rate.kd is required (a list)."),
    (lambda r: r["position"].__setitem__("kp", "stiff"), "gains.yaml: position.kp must be a list, got 'stiff'."),
    (lambda r: r["rates_hz"].__setitem__("position", 0),
     "gains.yaml: rates_hz.position must be in (0, 100000], got 0.0."),
    (lambda r: r["velocity"].__setitem__("tilt_limit_deg", 95),
     "gains.yaml: velocity.tilt_limit_deg must be in (0, 89]"),
    (lambda r: r.__setitem__("controller", "mpc"), "gains.yaml: controller must be one of 'pid', 'lee'; got 'mpc'."),
    (lambda r: r.__setitem__("extra", 1), "gains.yaml: extra is not a known setting"),
])
def test_bad_gain_file_is_one_sentence_naming_file_and_field(tmp_path, mutate, message):
    p = _gain_file(tmp_path, mutate)
    with pytest.raises(ConfigError) as e:
        load_gains(p)
    assert str(e.value).startswith(str(p.parent / message)), str(e.value)


def test_a_single_number_stands_for_all_three_axes(tmp_path):
    g = load_gains(_gain_file(tmp_path, lambda r: r["position"].__setitem__("kp", 3)))
    assert g.position.kp == (3.0, 3.0, 3.0)


def test_binary_gain_file_is_refused(tmp_path):
    p = tmp_path / "gains.yaml"
    p.write_bytes(bytes(range(256)))
    with pytest.raises(ConfigError, match="not a text file") as e:
        load_gains(p)
    assert str(p) in str(e.value)
    with pytest.raises(ConfigError, match="not a text file"):
        make_controller("crazyflie2", "pid", 1, gains=p)
