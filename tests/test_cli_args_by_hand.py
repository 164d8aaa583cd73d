"""viper_sim.cli_args: option types at every boundary, the one-line usage error, work limits, flags.

Expected values come from the ranges as declared (an open end excludes its value, a closed one
includes it), from argparse's own wording of a type error and from the messages' stated form.
"""

from __future__ import annotations

import argparse
import socket

import pytest

from viper_sim.cli_args import (
    SEED_MAX,
    OneLineParser,
    check_ray_address,
    check_work,
    flags,
    float_in,
    int_in,
    output_dir,
    output_file,
    positive_float,
    seed,
    share,
)
from viper_sim.errors import ConfigError, MapError


@pytest.mark.parametrize("kind, text, ok", [
    ((0, 1), "0", True), ((0, 1), "1", True), ((0, 1), "0.5", True), ((0, 1), "-1e-12", False),
    ((0, 1), "1.0000001", False), ((0, 1), "nan", False), ((0, 1), "inf", False), ((0, 1), "x", False),
    ((None, None), "1e300", True), ((None, None), "-inf", False),
])
def test_float_in_closed_range_boundaries(kind, text, ok):
    parse = float_in(*kind)
    if ok:
        assert parse(text) == float(text)
    else:
        with pytest.raises(argparse.ArgumentTypeError):
            parse(text)


def test_float_in_open_ends_and_the_expected_text():
    parse = float_in(0, 2, lo_open=True, hi_open=True)
    assert parse("1e-300") == 1e-300 and parse("1.999") == 1.999
    for bad in ("0", "2", "0.0", "2.0"):
        with pytest.raises(argparse.ArgumentTypeError, match=r"must be a number in \(0, 2\), got '" + bad + "'"):
            parse(bad)
    assert float_in(0, 2).__name__ == "a number in [0, 2]"
    assert float_in(0.5).__name__ == "a number >= 0.5"
    assert float_in(0, lo_open=True).__name__ == "a number > 0"
    assert float_in(hi=3).__name__ == "a number <= 3"
    assert float_in(hi=3, hi_open=True).__name__ == "a number < 3"
    assert float_in().__name__ == "a number finite"
    assert float_in(1e20, 2.5e20).__name__ == "a number in [1e+20, 2.5e+20]"
    # whole numbers print as integers below 1e15, in %g form from there on
    assert float_in(0, 1e6).__name__ == "a number in [0, 1000000]"
    assert float_in(hi=1e15 - 1).__name__ == "a number <= 999999999999999"
    assert float_in(hi=1e15).__name__ == "a number <= 1e+15"
    assert float_in(0.25, 2.5).__name__ == "a number in [0.25, 2.5]"
    with pytest.raises(argparse.ArgumentTypeError, match=r"^must be a number in \[0, 2\], got 'x'$"):
        float_in(0, 2)("x")
    assert positive_float("1e-9") == 1e-9
    with pytest.raises(argparse.ArgumentTypeError, match="> 0"):
        positive_float("0")
    assert share("0") == 0.0 and share("1") == 1.0
    with pytest.raises(argparse.ArgumentTypeError):
        share("1.5")


def test_int_in_boundaries_and_seeds():
    parse = int_in(1, 64)
    assert parse("1") == 1 and parse("64") == 64
    for bad in ("0", "65", "1.5", "ten", ""):
        with pytest.raises(argparse.ArgumentTypeError, match=r"must be an integer in \[1, 64\], got "):
            parse(bad)
    assert int_in(3).__name__ == "an integer >= 3" and int_in(hi=5).__name__ == "an integer <= 5"
    assert int_in(hi=5)("-100") == -100 and int_in(3)("10000000000") == 10**10
    assert seed("0") == 0 and seed(str(SEED_MAX)) == SEED_MAX == 2**32 - 1
    for bad in ("-1", str(2**32)):
        with pytest.raises(argparse.ArgumentTypeError):
            seed(bad)


def test_one_line_parser_names_the_option_and_exits_2(capsys):
    p = OneLineParser(prog="viper-sim maps show")
    p.add_argument("-s", "--scale", type=int_in(1, 64))
    p.add_argument("--out")
    with pytest.raises(SystemExit) as e:
        p.parse_args(["--scale", "0"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err == "viper-sim maps show: error: --scale must be an integer in [1, 64], got '0'. (see --help)\n"
    with pytest.raises(SystemExit):
        p.parse_args(["--out"])  # argparse's own wording, after the option and a colon
    assert capsys.readouterr().err == "viper-sim maps show: error: --out: expected one argument. (see --help)\n"
    with pytest.raises(SystemExit):
        p.parse_args(["--bogus"])
    assert capsys.readouterr().err == "viper-sim maps show: error: unrecognized arguments: --bogus. (see --help)\n"
    with pytest.raises(SystemExit):
        p.parse_args(["--boX"])                              # nothing but a trailing period is stripped
    assert capsys.readouterr().err == "viper-sim maps show: error: unrecognized arguments: --boX. (see --help)\n"
    with pytest.raises(SystemExit):
        p.parse_args(["--scale", "a: b"])                    # the option ends at the first ": "
    assert capsys.readouterr().err == ("viper-sim maps show: error: --scale must be an integer in [1, 64], "
                                       "got 'a: b'. (see --help)\n")


def test_a_message_ending_in_a_period_gets_exactly_one(tmp_path, capsys):
    p = OneLineParser(prog="viper-sim eval")
    p.add_argument("--out", type=output_dir)
    (tmp_path / "f").write_text("x")
    with pytest.raises(SystemExit):
        p.parse_args(["--out", str(tmp_path / "f")])
    err = capsys.readouterr().err
    assert err.startswith("viper-sim eval: error: --out") and err.endswith(". (see --help)\n")
    assert ".. (see --help)" not in err and str(tmp_path / "f") in err


def test_output_paths_are_checked_at_parse_time(tmp_path):
    assert output_file(str(tmp_path / "new" / "a.json")) == str(tmp_path / "new" / "a.json")
    assert output_dir(str(tmp_path)) == str(tmp_path)
    (tmp_path / "f").write_text("x")
    with pytest.raises(argparse.ArgumentTypeError, match="f"):
        output_dir(str(tmp_path / "f"))                   # a file where a folder belongs
    with pytest.raises(argparse.ArgumentTypeError):
        output_file(str(tmp_path / "f" / "a.json"))       # under a file
    with pytest.raises(argparse.ArgumentTypeError):
        output_file(str(tmp_path))                        # a folder where a file belongs


def test_check_work_at_its_limit_beyond_it_and_nan():
    check_work("the GIF", 100.0, 100.0, "frames", "lower --steps")    # at the limit: fine
    with pytest.raises(ConfigError) as e:
        check_work("the GIF", 1234567.0, 100.0, "frames", "lower --steps")
    assert str(e.value) == "the GIF would be 1,234,567 frames, more than the limit of 100 frames; lower --steps."
    with pytest.raises(ConfigError):
        check_work("the GIF", float("nan"), 100.0, "frames", "lower --steps")


def test_ray_addresses():
    check_ray_address(None)
    check_ray_address("auto")
    check_ray_address("local")
    for bad in ("nohost", ":80", "host:", "host:0", "host:65536", "host:http"):
        with pytest.raises(ConfigError, match=rf"--ray-address '{bad}': expected HOST:PORT"):
            check_ray_address(bad)
    with socket.socket() as s:                            # a port on 127.0.0.1 that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ConfigError) as e:
        check_ray_address(f"127.0.0.1:{port}", option="--head")
    assert str(e.value) == f"--head 127.0.0.1:{port}: no Ray cluster answers there (connection refused)."
    with pytest.raises(ConfigError, match="no Ray cluster answers there"):
        check_ray_address("127.0.0.1:1")                  # port 1 is a port: probed, not refused as malformed
    with pytest.raises(ConfigError, match="expected HOST:PORT"):
        check_ray_address(f"127.0.0.1:{port}X/")           # only slashes are stripped from the end
    with socket.socket() as srv:                          # and one that listens: accepted
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        check_ray_address(f"ray://127.0.0.1:{srv.getsockname()[1]}/")


def test_flags_say_the_flag_instead_of_the_words():
    names = {"map range": "--map-range", "map": "--map"}
    with pytest.raises(ConfigError) as e, flags(names):
        raise ConfigError("map range '3-1': expected LO-HI.")
    assert str(e.value) == "--map-range '3-1': expected LO-HI."     # the longest words first
    with pytest.raises(ConfigError) as e, flags(names):
        raise ConfigError("map: no such file.")
    assert str(e.value) == "--map: no such file."
    with pytest.raises(ConfigError) as e, flags(names):
        raise ConfigError("mapping is wrong.")                        # "map" followed by a letter: not the words
    assert str(e.value) == "mapping is wrong."
    with pytest.raises(MapError) as e, flags(names):                  # a subclass is left as it is
        raise MapError("map range bad.")
    assert str(e.value) == "map range bad."
    with flags(names):
        pass
