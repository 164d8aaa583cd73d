"""viper_sim.typed_config: one from_dict for every config (types, ranges, dotted paths, round trips)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import pytest

from viper_sim.errors import ConfigError
from viper_sim.typed_config import bounds, from_dict, read_yaml_mapping, replace_path, to_dict


@dataclass(frozen=True)
class Leaf:
    rate: float = field(default=1.0, metadata=bounds(0, 10, lo_open=True))
    count: int = field(default=2, metadata=bounds(1, 5))
    mode: Literal["a", "b"] = "a"
    gains: tuple[float, float, float] = field(default=(1.0, 1.0, 1.0), metadata=bounds(0, 100))


@dataclass(frozen=True)
class Root:
    name: str
    leaf: Leaf = field(default_factory=lambda: Leaf(rate=5.0, count=3))
    items: tuple[Leaf, ...] = ()
    label: str | None = None
    flags: dict[str, bool] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.name == "bad":
            raise ConfigError("name must not be 'bad'.")


def test_builds_a_frozen_tree_with_defaults_and_group_defaults():
    r = from_dict(Root, {"name": "x", "leaf": {"count": 4}, "items": [{}, {"mode": "b"}], "flags": {"k": True}})
    assert r.leaf == Leaf(rate=5.0, count=4)  # the group's own default rate (5.0), not the class's (1.0)
    assert r.items == (Leaf(), Leaf(mode="b"))
    assert r.label is None and r.flags == {"k": True}
    assert isinstance(r.leaf.gains, tuple)
    with pytest.raises(AttributeError):
        r.name = "y"  # frozen


@pytest.mark.parametrize("data, message", [
    ({"name": "x", "leaf": {"count": "ten"}}, "cfg.yaml: leaf.count must be an integer, got 'ten'."),
    ({"name": "x", "leaf": {"count": 0}}, "cfg.yaml: leaf.count must be in [1, 5], got 0."),
    ({"name": "x", "leaf": {"rate": 0}}, "cfg.yaml: leaf.rate must be in (0, 10], got 0.0."),
    ({"name": "x", "leaf": {"rate": float("nan")}}, "cfg.yaml: leaf.rate must be a finite number, got nan."),
    ({"name": "x", "leaf": {"rate": True}}, "cfg.yaml: leaf.rate must be a number, got True."),
    ({"name": "x", "leaf": {"mode": "c"}}, "cfg.yaml: leaf.mode must be one of 'a', 'b'; got 'c'."),
    ({"name": "x", "leaf": {"gains": [1, 2]}}, "cfg.yaml: leaf.gains must be a list of 3 items, got [1, 2]."),
    ({"name": "x", "leaf": {"gains": [1, 2, -3]}}, "cfg.yaml: leaf.gains must be in [0, 100], got -3.0."),
    ({"name": "x", "items": [5]}, "cfg.yaml: items[0] must be a mapping of settings, got 5."),
    ({"name": "x", "items": 5}, "cfg.yaml: items must be a list, got 5."),
    ({"name": "x", "leaf": {"speed": 1}}, "cfg.yaml: leaf.speed is not a known setting"),
    ({"leaf": {}}, "cfg.yaml: name is required (a string)."),
    ({"name": "bad"}, "cfg.yaml: name must not be 'bad'."),
])
def test_every_problem_is_one_sentence_naming_the_dotted_field(data, message):
    with pytest.raises(ConfigError) as e:
        from_dict(Root, data, "cfg.yaml")
    assert str(e.value).startswith(message), str(e.value)
    assert "\n" not in str(e.value)


def test_to_dict_round_trips_and_replace_path_revalidates():
    r = from_dict(Root, {"name": "x", "items": [{"count": 5}]})
    d = to_dict(r)
    assert d["leaf"]["gains"] == [1.0, 1.0, 1.0] and d["items"][0]["count"] == 5
    assert from_dict(Root, d) == r
    r2 = replace_path(r, "leaf.rate", 7.5)
    assert r2.leaf.rate == 7.5 and r.leaf.rate == 5.0
    with pytest.raises(ConfigError, match="leaf.rate"):
        replace_path(r, "leaf.rate", 11)


def test_read_yaml_mapping_refuses_binary_invalid_and_non_mapping_files(tmp_path):
    good = tmp_path / "a.yaml"
    good.write_text("name: x\n")
    assert read_yaml_mapping(good) == {"name": "x"}
    cases = {
        "binary.yaml": (b"\x89PNG\r\n\x1a\n\xff\xfe\x00", "not a text file"),
        "broken.yaml": (b"a: [1, 2\n", "not valid YAML"),
        "list.yaml": (b"- 1\n- 2\n", "expected a mapping"),
    }
    for name, (content, word) in cases.items():
        p = tmp_path / name
        p.write_bytes(content)
        with pytest.raises(ConfigError, match=word) as e:
            read_yaml_mapping(p, "test")
        assert str(p) in str(e.value)
    with pytest.raises(ConfigError, match="no such test file"):
        read_yaml_mapping(tmp_path / "missing.yaml", "test")
    with pytest.raises(ConfigError, match="found a directory"):
        read_yaml_mapping(tmp_path, "test")
