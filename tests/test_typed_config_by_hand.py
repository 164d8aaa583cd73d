"""viper_sim.typed_config by hand: every range end open and closed, every type's refusal sentence, unions,
Literal fields (with the YAML 1.1 boolean words), nested groups and their defaults, ``Checked`` configs,
``to_dict`` / YAML round trips, ``read_yaml_mapping`` and ``replace_path``.

The expected sentences follow the forms the module's docstrings and the project's error rule give (one
sentence naming the dotted field, the range as ``in [lo, hi]`` / ``>= lo`` / ``< hi``, and the value); each
input is chosen so that the right answer is known before running anything: a value exactly at a closed end
is accepted, the same value at an open end is refused, a value a hair outside a closed end is refused.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional

import pytest
import yaml

from viper_sim.errors import ConfigError
from viper_sim.typed_config import (
    Checked,
    bounds,
    bounds_text,
    check_fields,
    from_dict,
    read_yaml_mapping,
    replace_path,
    to_dict,
)


def refused(cls, data, where="t.yaml") -> str:
    with pytest.raises(ConfigError) as e:
        from_dict(cls, data, where)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


# --- ranges: the text of every kind of range --------------------------------------------------------------

@pytest.mark.parametrize("meta, text", [
    (bounds(1, 16), "in [1, 16]"),
    (bounds(0, 10, lo_open=True), "in (0, 10]"),
    (bounds(0, 10, hi_open=True), "in [0, 10)"),
    (bounds(0, 1, lo_open=True, hi_open=True), "in (0, 1)"),
    (bounds(0), ">= 0"),
    (bounds(0, lo_open=True), "> 0"),
    (bounds(hi=5), "<= 5"),
    (bounds(hi=5, hi_open=True), "< 5"),
    (bounds(0.25, 2.5), "in [0.25, 2.5]"),
    (bounds(-3, -1), "in [-3, -1]"),
    (bounds(1e-6), ">= 1e-06"),
    (bounds(hi=1_000_000), "<= 1e+06"),
])
def test_bounds_text_words_every_kind_of_range(meta, text):
    assert bounds_text(meta) == text


def test_bounds_metadata_keeps_the_ends_and_the_doc():
    assert bounds(1, 2, lo_open=True, doc="metres") == {"bounds": (1, 2, True, False), "doc": "metres"}
    assert bounds() == {"bounds": (None, None, False, False), "doc": ""}


# --- numbers at both ends of closed and open ranges, through from_dict ----------------------------------

@dataclass(frozen=True)
class Ranges:
    closed: float = field(default=5.0, metadata=bounds(0, 10))
    lo_open: float = field(default=5.0, metadata=bounds(0, 10, lo_open=True))
    hi_open: float = field(default=5.0, metadata=bounds(0, 10, hi_open=True))
    at_least: float = field(default=5.0, metadata=bounds(2))
    above: float = field(default=5.0, metadata=bounds(2, lo_open=True))
    at_most: float = field(default=5.0, metadata=bounds(hi=8))
    below: float = field(default=5.0, metadata=bounds(hi=8, hi_open=True))
    count: int = field(default=3, metadata=bounds(1, 16))
    plain: float = 0.0  # no bounds: any finite number


@pytest.mark.parametrize("name, value", [
    ("closed", 0), ("closed", 10), ("closed", 0.0), ("closed", 10.0),
    ("lo_open", 1e-9), ("lo_open", 10),
    ("hi_open", 0), ("hi_open", 9.999999),
    ("at_least", 2), ("above", 2.000001), ("at_most", 8), ("below", 7.999999),
    ("count", 1), ("count", 16),
    ("plain", -1e300), ("plain", 1e300),
])
def test_a_value_at_a_closed_end_or_just_inside_an_open_one_is_accepted(name, value):
    cfg = from_dict(Ranges, {name: value})
    assert getattr(cfg, name) == value


@pytest.mark.parametrize("name, value, message", [
    ("closed", -0.001, "t.yaml: closed must be in [0, 10], got -0.001."),
    ("closed", 10.5, "t.yaml: closed must be in [0, 10], got 10.5."),
    ("lo_open", 0, "t.yaml: lo_open must be in (0, 10], got 0.0."),
    ("lo_open", -1, "t.yaml: lo_open must be in (0, 10], got -1.0."),
    ("lo_open", 10.01, "t.yaml: lo_open must be in (0, 10], got 10.01."),
    ("hi_open", 10, "t.yaml: hi_open must be in [0, 10), got 10.0."),
    ("hi_open", -0.5, "t.yaml: hi_open must be in [0, 10), got -0.5."),
    ("at_least", 1.5, "t.yaml: at_least must be >= 2, got 1.5."),
    ("above", 2, "t.yaml: above must be > 2, got 2.0."),
    ("at_most", 8.5, "t.yaml: at_most must be <= 8, got 8.5."),
    ("below", 8, "t.yaml: below must be < 8, got 8.0."),
    ("count", 0, "t.yaml: count must be in [1, 16], got 0."),
    ("count", 17, "t.yaml: count must be in [1, 16], got 17."),
])
def test_a_value_past_an_end_is_refused_naming_field_range_and_value(name, value, message):
    assert refused(Ranges, {name: value}) == message


# --- every type's conversion and refusal ----------------------------------------------------------------

@dataclass(frozen=True)
class Types:
    n: int = 0
    x: float = 0.0
    flag: bool = False
    s: str = ""
    pair: tuple[int, str] = (0, "")
    many: tuple[float, ...] = ()
    names: list[str] = field(default_factory=list)
    table: dict[str, int] = field(default_factory=dict)
    opt: Optional[int] = None
    either: int | str = 0
    maybe_either: int | str | None = None
    word_or_int: Literal["auto"] | int = "auto"
    anything: Any = None
    where: Path = Path(".")


def test_numbers_convert_the_way_yaml_values_need():
    cfg = from_dict(Types, {"n": 3.0, "x": 2})
    assert cfg.n == 3 and type(cfg.n) is int  # an integral float (YAML "3.0") is an integer
    assert cfg.x == 2.0 and type(cfg.x) is float  # an int is a number
    assert from_dict(Types, {"n": -7}).n == -7


@pytest.mark.parametrize("data, message", [
    ({"n": 3.5}, "t.yaml: n must be an integer, got 3.5."),
    ({"n": True}, "t.yaml: n must be an integer, got True."),
    ({"n": "3"}, "t.yaml: n must be an integer, got '3'."),
    ({"n": float("inf")}, "t.yaml: n must be an integer, got inf."),
    ({"n": None}, "t.yaml: n must be an integer, got None."),
    ({"x": False}, "t.yaml: x must be a number, got False."),
    ({"x": "1.5"}, "t.yaml: x must be a number, got '1.5'."),
    ({"x": float("inf")}, "t.yaml: x must be a finite number, got inf."),
    ({"x": float("-inf")}, "t.yaml: x must be a finite number, got -inf."),
    ({"x": float("nan")}, "t.yaml: x must be a finite number, got nan."),
    ({"flag": 1}, "t.yaml: flag must be true or false, got 1."),
    ({"flag": "yes"}, "t.yaml: flag must be true or false, got 'yes'."),
    ({"s": 5}, "t.yaml: s must be a string, got 5."),
    ({"s": None}, "t.yaml: s must be a string, got None."),
    ({"pair": [1]}, "t.yaml: pair must be a list of 2 items, got [1]."),
    ({"pair": [1, "a", "b"]}, "t.yaml: pair must be a list of 2 items, got [1, 'a', 'b']."),
    ({"pair": ["a", "a"]}, "t.yaml: pair[0] must be an integer, got 'a'."),
    ({"pair": [1, 2]}, "t.yaml: pair[1] must be a string, got 2."),
    ({"pair": "ab"}, "t.yaml: pair must be a list, got 'ab'."),
    ({"many": [1, 2, "z"]}, "t.yaml: many[2] must be a number, got 'z'."),
    ({"many": {"a": 1}}, "t.yaml: many must be a list, got {'a': 1}."),
    ({"names": ["a", 3]}, "t.yaml: names[1] must be a string, got 3."),
    ({"table": [1]}, "t.yaml: table must be a mapping, got [1]."),
    ({"table": {"k": "v"}}, "t.yaml: table.k must be an integer, got 'v'."),
    ({"table": {3: 1}}, "t.yaml: table must be a string, got 3."),
    ({"opt": "x"}, "t.yaml: opt must be an integer, got 'x'."),
    ({"either": [1]}, "t.yaml: either must be an integer or a string, got [1]."),
    ({"either": None}, "t.yaml: either must be an integer or a string, got None."),
    ({"maybe_either": [1]}, "t.yaml: maybe_either must be an integer or a string or null, got [1]."),
    ({"word_or_int": "x"}, "t.yaml: word_or_int must be 'auto' or an integer, got 'x'."),
    ({"word_or_int": 1.5}, "t.yaml: word_or_int must be 'auto' or an integer, got 1.5."),
])
def test_every_type_refuses_a_wrong_value_in_one_sentence(data, message):
    assert refused(Types, data) == message


def test_containers_come_back_as_their_annotated_types():
    cfg = from_dict(Types, {"pair": [4, "b"], "many": [1, 2.5], "names": ("a", "b"), "table": {"k": 2},
                            "opt": 5, "either": "word", "anything": {"free": [1]}, "where": Path("/tmp")})
    assert cfg.pair == (4, "b") and type(cfg.pair) is tuple
    assert cfg.many == (1.0, 2.5) and type(cfg.many) is tuple and type(cfg.many[0]) is float
    assert cfg.names == ["a", "b"] and type(cfg.names) is list
    assert cfg.table == {"k": 2}
    assert cfg.opt == 5 and from_dict(Types, {"opt": None}).opt is None
    assert cfg.either == "word" and from_dict(Types, {"either": 7}).either == 7
    assert from_dict(Types, {"maybe_either": None}).maybe_either is None
    assert from_dict(Types, {"word_or_int": 3}).word_or_int == 3 and from_dict(Types, {}).word_or_int == "auto"
    assert cfg.anything == {"free": [1]}
    assert cfg.where == Path("/tmp")
    assert from_dict(Types, {"many": []}).many == ()


def test_an_annotation_the_module_has_no_rule_for_accepts_its_own_instances_only():
    assert from_dict(Types, {"where": Path("a")}).where == Path("a")
    msg = refused(Types, {"where": "a"})
    assert msg.startswith("t.yaml: where must be ") and msg.endswith(", got 'a'.") and "Path" in msg


# --- bounds on sequences and inside unions --------------------------------------------------------------

@dataclass(frozen=True)
class Seq:
    gains: tuple[float, float, float] = field(default=(1.0, 1.0, 1.0), metadata=bounds(0, 100))
    steps: tuple[int, ...] = field(default=(1,), metadata=bounds(1, lo_open=False))
    rates: list[float] = field(default_factory=list, metadata=bounds(0, 1, hi_open=True))
    maybe: Optional[float] = field(default=None, metadata=bounds(0, 1))


@pytest.mark.parametrize("data, message", [
    ({"gains": [0, 100, 100.5]}, "t.yaml: gains must be in [0, 100], got 100.5."),
    ({"gains": [-1, 5, 5]}, "t.yaml: gains must be in [0, 100], got -1.0."),
    ({"steps": [3, 1, 0]}, "t.yaml: steps must be >= 1, got 0."),
    ({"rates": [0.5, 1.0]}, "t.yaml: rates must be in [0, 1), got 1.0."),
    ({"maybe": 1.5}, "t.yaml: maybe must be in [0, 1], got 1.5."),
    ({"maybe": -0.5}, "t.yaml: maybe must be in [0, 1], got -0.5."),
])
def test_bounds_hold_for_every_element_of_a_sequence_and_inside_an_optional(data, message):
    assert refused(Seq, data) == message


def test_sequence_ends_are_accepted():
    cfg = from_dict(Seq, {"gains": [0, 100, 50], "steps": [1, 99], "rates": [0, 0.999], "maybe": 1})
    assert cfg.gains == (0.0, 100.0, 50.0) and cfg.steps == (1, 99) and cfg.rates == [0.0, 0.999]
    assert cfg.maybe == 1.0
    assert from_dict(Seq, {"maybe": None}).maybe is None
    assert from_dict(Seq, {"maybe": 0}).maybe == 0.0


# --- Literal fields ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Lits:
    mode: Literal["fast", "slow"] = "fast"
    switch: Literal["on", "off", "auto"] = "auto"
    answer: Literal["yes", "no"] = "yes"
    upper: Literal["Off", "Full"] = "Full"
    ambiguous: Literal["on", "yes", "other"] = "other"
    level: Literal[1, 2] = 1


@pytest.mark.parametrize("data, expected", [
    ({"mode": "slow"}, ("mode", "slow")),
    ({"switch": True}, ("switch", "on")),    # YAML 1.1 read `switch: on` as True
    ({"switch": False}, ("switch", "off")),  # and `switch: off` as False
    ({"answer": True}, ("answer", "yes")),
    ({"answer": False}, ("answer", "no")),
    ({"upper": False}, ("upper", "Off")),    # the word's case does not matter
    ({"level": 2}, ("level", 2)),
])
def test_literal_choices_and_the_yaml_boolean_words(data, expected):
    name, value = expected
    got = getattr(from_dict(Lits, data), name)
    assert got == value and type(got) is type(value)


@pytest.mark.parametrize("data, message", [
    ({"mode": "medium"}, "t.yaml: mode must be one of 'fast', 'slow'; got 'medium'."),
    ({"mode": True}, "t.yaml: mode must be one of 'fast', 'slow'; got True."),  # no boolean word among them
    ({"mode": "FAST"}, "t.yaml: mode must be one of 'fast', 'slow'; got 'FAST'."),
    ({"upper": True}, "t.yaml: upper must be one of 'Off', 'Full'; got True."),  # True is not "Off"
    ({"ambiguous": True}, "t.yaml: ambiguous must be one of 'on', 'yes', 'other'; got True."),  # two words
    ({"level": 1.0}, "t.yaml: level must be one of 1, 2; got 1.0."),  # the type must match too
    ({"level": True}, "t.yaml: level must be one of 1, 2; got True."),  # True == 1 but is no choice
    ({"level": 3}, "t.yaml: level must be one of 1, 2; got 3."),
])
def test_a_literal_refuses_everything_else(data, message):
    assert refused(Lits, data) == message


# --- nested groups, defaults, required fields, unknown keys, paths -------------------------------------

@dataclass(frozen=True)
class Inner:
    a: int = 1
    b: float = field(default=2.0, metadata=bounds(0, 5))


@dataclass(frozen=True)
class Outer:
    name: str
    inner: Inner = field(default_factory=lambda: Inner(a=10))
    plain_default: Inner = Inner(b=4.0)
    no_default: Inner = field(default_factory=Inner)
    extra: Optional[Inner] = None


@dataclass(frozen=True)
class WithDerived:
    kept: int = 0
    derived: int = field(default=0, init=False)  # not a setting: from_dict does not take it


def test_a_groups_missing_settings_take_the_groups_own_default():
    cfg = from_dict(Outer, {"name": "n", "inner": {"b": 1.0}, "plain_default": {"a": 7}, "no_default": {"a": 3}})
    assert cfg.inner == Inner(a=10, b=1.0)  # a from the factory's Inner(a=10), not the class default 1
    assert cfg.plain_default == Inner(a=7, b=4.0)  # b from the instance default Inner(b=4.0)
    assert cfg.no_default == Inner(a=3, b=2.0)
    whole = from_dict(Outer, {"name": "n"})
    assert whole.inner == Inner(a=10) and whole.plain_default == Inner(b=4.0) and whole.extra is None
    assert from_dict(Outer, {"name": "n", "inner": {}}).inner == Inner(a=10)
    assert from_dict(Outer, {"name": "n", "extra": {"a": 2}}).extra == Inner(a=2)


def test_an_instance_or_none_is_accepted_for_a_whole_config():
    cfg = Outer(name="z")
    assert from_dict(Outer, cfg) is cfg
    assert from_dict(Inner, None) == Inner()
    assert from_dict(Outer, {"name": "n", "inner": Inner(a=5)}).inner == Inner(a=5)


@pytest.mark.parametrize("where, data, message", [
    ("t.yaml", {"name": "n", "inner": {"b": 6}}, "t.yaml: inner.b must be in [0, 5], got 6.0."),
    ("t.yml", {"name": "n", "inner": {"a": "x"}}, "t.yml: inner.a must be an integer, got 'x'."),
    ("t.json", {"name": 1}, "t.json: name must be a string, got 1."),
    ("sac", {"name": "n", "extra": {"b": -1}}, "sac.extra.b must be in [0, 5], got -1.0."),
    ("config", {}, "config.name is required (a string)."),
    ("t.yaml", {"name": "n", "inner": 3}, "t.yaml: inner must be a mapping of settings, got 3."),
    ("t.yaml", {"name": "n", "extra": 3}, "t.yaml: extra must be a mapping of settings, got 3."),
    ("t.yaml", [1, 2], "t.yaml must be a mapping of settings, got [1, 2]."),
    ("t.yaml", {"name": "n", "no_such": 3},
     "t.yaml: no_such is not a known setting; expected one of extra, inner, name, no_default, plain_default."),
    ("t.yaml", {"zeta": 1, "alpha": 2, "name": "n"},
     "t.yaml: zeta is not a known setting; expected one of extra, inner, name, no_default, plain_default."),
    ("t.yaml", {"name": "n", "inner": {"c": 1}}, "t.yaml: inner.c is not a known setting; expected one of a, b."),
])
def test_every_problem_names_its_dotted_path(where, data, message):
    assert refused(Outer, data, where) == message


@dataclass(frozen=True)
class Required:
    need: tuple[int, ...]
    also: Inner


def test_a_field_that_is_not_an_init_argument_is_not_a_setting():
    assert refused(WithDerived, {"derived": 1}) == "t.yaml: derived is not a known setting; expected one of kept."
    assert from_dict(WithDerived, {"kept": 2}).kept == 2


@dataclass(frozen=True)
class RequiredMore:
    table: dict[str, int]
    flag: bool
    ratio: float
    pick: Literal["a", "b"]


def test_required_fields_name_their_type():
    assert refused(Required, {}) == "t.yaml: need is required (a list)."
    assert refused(Required, {"need": [1]}) == "t.yaml: also is required (a mapping)."
    assert refused(RequiredMore, {}) == "t.yaml: table is required (a mapping)."
    assert refused(RequiredMore, {"table": {}}) == "t.yaml: flag is required (true or false)."
    assert refused(RequiredMore, {"table": {}, "flag": True}) == "t.yaml: ratio is required (a number)."
    assert refused(RequiredMore, {"table": {}, "flag": True, "ratio": 1}) == "t.yaml: pick is required ('a' or 'b')."
    assert from_dict(Required, {"need": [1], "also": {}}) == Required(need=(1,), also=Inner())


@dataclass(frozen=True)
class CrossField:
    lo: float = 0.0
    hi: float = 1.0

    def __post_init__(self):
        if self.lo > self.hi:
            raise ConfigError(f"lo ({self.lo:g}) must not exceed hi ({self.hi:g}).")
        if self.lo == -1:
            raise ValueError("minus one is not allowed")
        if self.lo == -2:
            raise ConfigError("t.yaml: already names the file.")


def test_a_rule_across_fields_is_prefixed_with_the_file_once():
    assert refused(CrossField, {"lo": 2, "hi": 1}) == "t.yaml: lo (2) must not exceed hi (1)."
    assert refused(CrossField, {"lo": -1}) == "t.yaml: minus one is not allowed."
    assert refused(CrossField, {"lo": -2}) == "t.yaml: already names the file."
    assert from_dict(CrossField, {"lo": 1, "hi": 1}) == CrossField(1.0, 1.0)


# --- Checked: configs built in code are checked on construction ----------------------------------------

@dataclass(frozen=True)
class Noise(Checked):
    WHAT = "IMU noise"
    density: float = field(default=0.1, metadata=bounds(0))
    axes: tuple[float, float] = field(default=(1.0, 1.0), metadata=bounds(0, 2, hi_open=True))
    kind: Literal["white", "pink"] = "white"
    free: float = 0.0


@dataclass(frozen=True)
class Unnamed(Checked):
    rate: int = field(default=1, metadata=bounds(1, 4))


@pytest.mark.parametrize("kwargs, message", [
    ({"density": -1.0}, "IMU noise density must be >= 0, got -1.0."),
    ({"density": float("nan")}, "IMU noise density must be a finite number, got nan."),
    ({"density": float("inf")}, "IMU noise density must be a finite number, got inf."),
    ({"axes": (1.0, 2.0)}, "IMU noise axes must be in [0, 2), got 2.0."),
    ({"axes": (float("inf"), 1.0)}, "IMU noise axes must be a finite number, got (inf, 1.0)."),
    ({"kind": "brown"}, "IMU noise kind must be one of 'white', 'pink'; got 'brown'."),
])
def test_checked_configs_refuse_bad_values_on_construction(kwargs, message):
    with pytest.raises(ConfigError) as e:
        Noise(**kwargs)
    assert str(e.value) == message


def test_checked_configs_accept_the_ends_and_name_themselves_by_class_when_unnamed():
    assert Noise(density=0.0, axes=(0.0, 1.999), kind="pink", free=float("nan")).kind == "pink"  # free: unchecked
    assert Unnamed(rate=4).rate == 4 and Unnamed(rate=1).rate == 1
    with pytest.raises(ConfigError) as e:
        Unnamed(rate=5)
    assert str(e.value) == "Unnamed rate must be in [1, 4], got 5."
    with pytest.raises(ConfigError) as e:
        Unnamed(rate=0)
    assert str(e.value) == "Unnamed rate must be in [1, 4], got 0."
    # through from_dict a Checked config's own rule names the file first
    assert refused(Noise, {"density": -2}) == "t.yaml: density must be >= 0, got -2.0."


def test_check_fields_names_what_it_is_told():
    bad = dataclasses.replace(Noise(), density=0.5)
    object.__setattr__(bad, "density", -0.5)
    with pytest.raises(ConfigError) as e:
        check_fields(bad, "gyro")
    assert str(e.value) == "gyro density must be >= 0, got -0.5."
    object.__setattr__(bad, "density", 0.5)
    object.__setattr__(bad, "kind", 1)
    with pytest.raises(ConfigError, match=r"^gyro kind must be one of 'white', 'pink'; got 1\.$"):
        check_fields(bad, "gyro")


# --- to_dict and YAML round trips ----------------------------------------------------------------------

def test_to_dict_gives_plain_yaml_ready_values():
    cfg = from_dict(Types, {"pair": [1, "a"], "many": [0.5], "names": ["x"], "table": {"k": 1},
                            "where": Path("/a/b")})
    d = to_dict(cfg)
    assert d == {"n": 0, "x": 0.0, "flag": False, "s": "", "pair": [1, "a"], "many": [0.5], "names": ["x"],
                 "table": {"k": 1}, "opt": None, "either": 0, "maybe_either": None, "word_or_int": "auto",
                 "anything": None, "where": "/a/b"}
    assert to_dict(Inner) is Inner  # a class is not an instance: left alone
    assert to_dict({"k": (1, (2, 3))}) == {"k": [1, [2, 3]]}
    nested = to_dict(from_dict(Outer, {"name": "n"}))
    assert nested["inner"] == {"a": 10, "b": 2.0} and nested["extra"] is None
    assert from_dict(Outer, nested) == from_dict(Outer, {"name": "n"})


def test_round_trips_through_yaml_text_keep_every_value_and_type():
    cfg = from_dict(Lits, {"switch": "off", "answer": "no", "upper": "Off", "level": 2})
    text = yaml.safe_dump(to_dict(cfg))
    back = from_dict(Lits, yaml.safe_load(text))
    assert back == cfg and back.switch == "off"
    # a hand-written file with unquoted YAML 1.1 words still means the words
    hand = from_dict(Lits, yaml.safe_load("switch: off\nanswer: yes\nupper: off\n"))
    assert (hand.switch, hand.answer, hand.upper) == ("off", "yes", "Off")
    seq = from_dict(Seq, yaml.safe_load("gains: [0, 100, 1.5]\nsteps: [2]\n"))
    assert from_dict(Seq, yaml.safe_load(yaml.safe_dump(to_dict(seq)))) == seq
    assert seq.gains == (0.0, 100.0, 1.5)


# --- read_yaml_mapping ----------------------------------------------------------------------------------

def test_read_yaml_mapping_reads_a_mapping_and_an_empty_file(tmp_path):
    p = tmp_path / "m.yaml"
    p.write_text("a: 1\nb: [x, y]\n")
    assert read_yaml_mapping(p) == {"a": 1, "b": ["x", "y"]}
    assert read_yaml_mapping(str(p)) == {"a": 1, "b": ["x", "y"]}
    empty = tmp_path / "e.yaml"
    empty.write_text("")
    assert read_yaml_mapping(empty) == {}
    comment = tmp_path / "c.yaml"
    comment.write_text("# nothing here\n")
    assert read_yaml_mapping(comment) == {}


def test_read_yaml_mapping_refusals_name_the_file_and_what_it_was_read_as(tmp_path):
    missing = tmp_path / "none.yaml"
    with pytest.raises(ConfigError) as e:
        read_yaml_mapping(missing, "mission")
    assert str(e.value) == f"{missing}: no such mission file."
    with pytest.raises(ConfigError) as e:
        read_yaml_mapping(missing)
    assert str(e.value) == f"{missing}: no such config file."
    with pytest.raises(ConfigError) as e:
        read_yaml_mapping(tmp_path, "mission")
    assert str(e.value) == f"{tmp_path}: expected a mission file, found a directory."
    scalar = tmp_path / "s.yaml"
    scalar.write_text("42\n")
    with pytest.raises(ConfigError) as e:
        read_yaml_mapping(scalar)
    assert str(e.value) == f"{scalar}: expected a mapping of settings at the top level, got int."
    lst = tmp_path / "l.yaml"
    lst.write_text("- a\n")
    with pytest.raises(ConfigError) as e:
        read_yaml_mapping(lst)
    assert str(e.value) == f"{lst}: expected a mapping of settings at the top level, got list."
    broken = tmp_path / "b.yaml"
    broken.write_text("a: [1,\nb: 2\n")
    with pytest.raises(ConfigError) as e:
        read_yaml_mapping(broken)
    msg = str(e.value)
    assert msg.startswith(f"{broken}: not valid YAML (") and msg.endswith(").") and "\n" not in msg
    binary = tmp_path / "x.yaml"
    binary.write_bytes(b"\xff\xfe\xfa\x00")
    with pytest.raises(ConfigError) as e:
        read_yaml_mapping(binary)
    assert str(e.value) == f"{binary}: not a text file (expected YAML)."


# --- replace_path --------------------------------------------------------------------------------------

def test_replace_path_sets_one_field_and_revalidates():
    cfg = from_dict(Outer, {"name": "n"})
    assert replace_path(cfg, "name", "m").name == "m"
    two = replace_path(cfg, "inner.b", 5)
    assert two.inner == Inner(a=10, b=5.0) and cfg.inner.b == 2.0 and two.plain_default == cfg.plain_default
    filled = replace_path(cfg, "extra.a", 4)  # a group that is None becomes a fresh group
    assert filled.extra == Inner(a=4)
    with pytest.raises(ConfigError) as e:
        replace_path(cfg, "inner.b", 5.5)
    assert str(e.value) == "config.inner.b must be in [0, 5], got 5.5."
    with pytest.raises(ConfigError) as e:
        replace_path(cfg, "nope.b", 1)
    assert str(e.value) == "nope.b: 'nope' is not a known setting."
    with pytest.raises(ConfigError) as e:
        replace_path(cfg, "inner.zz.q", 1)
    assert str(e.value) == "inner.zz.q: 'zz' is not a known setting."
    with pytest.raises(ConfigError) as e:
        replace_path(cfg, "name.x", 1)
    assert str(e.value) == "name.x: 'name' is not a group of settings."
    with pytest.raises(ConfigError) as e:
        replace_path(cfg, "inner.c", 1)
    assert str(e.value).startswith("config.inner.c is not a known setting")
