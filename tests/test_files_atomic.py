"""Atomic writes (viper_sim/io_atomic.py): a crash at any point leaves the old file or the new one.

Failures are injected mid-write (the payload half written, then an error) and at the rename;
the old bytes must survive whole and no temporary may be left beside the target.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from viper_sim import io_atomic
from viper_sim.errors import ViperError
from viper_sim.io_atomic import atomic_path, json_ready, write_bytes_atomic, write_json_atomic, write_text_atomic

OLD = "old contents, complete\n" * 50


def listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_writes_the_text_and_creates_missing_folders(tmp_path):
    target = tmp_path / "a" / "b" / "out.txt"
    write_text_atomic(target, "hello\n")
    assert target.read_text() == "hello\n"
    assert listing(target.parent) == ["out.txt"]
    write_bytes_atomic(target, b"\x00\x01bytes")
    assert target.read_bytes() == b"\x00\x01bytes"
    assert listing(target.parent) == ["out.txt"]


def test_a_failure_half_way_through_the_write_keeps_the_old_bytes_and_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "summary.json"
    target.write_text(OLD)
    real_write_text = Path.write_text

    def half_then_crash(self, data, *a, **k):
        real_write_text(self, data[: len(data) // 2], *a, **k)  # the bytes are on disk, then the "crash"
        raise OSError("disk full")

    monkeypatch.setattr(Path, "write_text", half_then_crash)
    with pytest.raises((OSError, ViperError), match="disk full"):
        write_text_atomic(target, "new " * 1000)
    monkeypatch.undo()
    assert target.read_text() == OLD
    assert listing(tmp_path) == ["summary.json"]


def test_a_failure_at_the_rename_keeps_the_old_bytes_and_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "runs.csv"
    target.write_bytes(OLD.encode())
    calls = []

    def failing_replace(src, dst):
        calls.append((Path(src), Path(dst)))
        raise OSError("rename failed")

    monkeypatch.setattr(io_atomic.os, "replace", failing_replace)
    with pytest.raises((OSError, ViperError), match="rename failed"):
        write_bytes_atomic(target, b"new bytes")
    monkeypatch.undo()
    assert target.read_bytes() == OLD.encode()
    assert listing(tmp_path) == ["runs.csv"]
    # the rename was attempted from a temporary beside the target (same folder: same file system)
    (src, dst), = calls
    assert dst == target and src.parent == target.parent and src != target


def test_an_exception_inside_the_block_keeps_the_old_file(tmp_path):
    target = tmp_path / "ckpt.pt"
    target.write_text(OLD)
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("partial")
            raise RuntimeError("trainer crashed")
    assert target.read_text() == OLD
    assert listing(tmp_path) == ["ckpt.pt"]


def test_the_new_file_arrives_by_rename_not_by_copying_over_the_old_one(tmp_path):
    """A reader that opened the old file before the write still reads the old bytes whole
    (a rename swaps the directory entry; writing into the target would change them), and the
    target is the very file that was written (same inode as the temporary)."""
    target = tmp_path / "summary.json"
    target.write_text(OLD)
    with open(target) as reader:
        with atomic_path(target) as tmp:
            tmp.write_text("new\n")
            tmp_inode = tmp.stat().st_ino
            assert tmp.parent == target.parent and tmp.name.startswith(".summary.json.")
            assert target.read_text() == OLD  # nothing touches the target before the rename
        assert reader.read() == OLD
    assert target.read_text() == "new\n"
    assert target.stat().st_ino == tmp_inode
    assert listing(tmp_path) == ["summary.json"]


def test_the_file_gets_the_mode_an_ordinary_open_would_give(tmp_path):
    old_umask = os.umask(0o027)
    try:
        write_text_atomic(tmp_path / "x.txt", "x")
        (tmp_path / "ref.txt").write_text("x")
    finally:
        os.umask(old_umask)
    assert (tmp_path / "x.txt").stat().st_mode & 0o777 == 0o640
    assert (tmp_path / "ref.txt").stat().st_mode & 0o777 == 0o640


def test_json_ready_and_write_json_atomic(tmp_path):
    value = {"a": np.float32(1.5), "b": [np.int64(3), float("nan")], "c": np.array([1.0, np.inf]),
             "d": (np.bool_(True), "s"), "e": None}
    assert json_ready(value) == {"a": 1.5, "b": [3, None], "c": [1.0, None], "d": [True, "s"], "e": None}
    assert type(json_ready(np.int64(3))) is int and type(json_ready(np.bool_(False))) is bool
    out = write_json_atomic(tmp_path / "s.json", value)
    assert out == tmp_path / "s.json"
    text = out.read_text()
    assert write_json_atomic(tmp_path / "t.json", {"k": [1]}).read_text() == '{\n  "k": [\n    1\n  ]\n}\n'
    (tmp_path / "t.json").unlink()
    assert json.loads(text) == {"a": 1.5, "b": [3, None], "c": [1.0, None], "d": [True, "s"], "e": None}
    assert listing(tmp_path) == ["s.json"]


def test_a_name_near_the_file_system_limit_still_gets_a_temporary_beside_it(tmp_path):
    target = tmp_path / ("n" * 240 + ".json")  # the temporary's prefix and suffix would pass NAME_MAX
    write_text_atomic(target, "ok")
    assert target.read_text() == "ok" and listing(tmp_path) == [target.name]


def test_folders_that_cannot_be_made_are_one_sentence_and_nothing_is_left(tmp_path):
    (tmp_path / "afile").write_text("x")
    target = tmp_path / "new" / "deeper"
    target.mkdir(parents=True)
    (target / "blocker").write_text("x")
    with pytest.raises(ViperError, match=r"blocker/sub: cannot write there \(a part of the path is a file"):
        write_text_atomic(target / "blocker" / "sub" / "out.json", "x")
    assert listing(target) == ["blocker"]
    with pytest.raises(ViperError, match="afile/a"):
        write_text_atomic(tmp_path / "afile" / "a" / "b.txt", "x")
    assert listing(tmp_path) == ["afile", "new"]


def test_an_unlisted_os_error_is_named_by_its_own_text(tmp_path, monkeypatch):
    import errno

    def broken(self, data, *a, **k):
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(Path, "write_text", broken)
    with pytest.raises(ViperError, match=r"out\.txt: cannot write there \(input/output error\)\.$"):
        write_text_atomic(tmp_path / "out.txt", "x")
    monkeypatch.undo()
    assert listing(tmp_path) == []


# The pre-flight output check: refuses a path before any work starts, with one sentence naming the
# path and the reason, and creates nothing.

from viper_sim.errors import OutputError  # noqa: E402
from viper_sim.io_atomic import check_output_path, make_dirs  # noqa: E402


def refused(path, kind="file") -> str:
    with pytest.raises(OutputError) as info:
        check_output_path(path, kind)
    return str(info.value)


def test_check_output_path_accepts_new_and_existing_paths_and_creates_nothing(tmp_path):
    new_file = tmp_path / "not" / "yet" / "there.json"
    assert check_output_path(new_file) == new_file and isinstance(check_output_path(str(new_file)), Path)
    assert check_output_path(new_file, "dir") == new_file  # a folder still to be made: fine
    (tmp_path / "old.json").write_text("x")
    assert check_output_path(tmp_path / "old.json", "file") == tmp_path / "old.json"
    assert check_output_path(tmp_path, "dir") == tmp_path
    assert listing(tmp_path) == ["old.json"]


def test_check_output_path_refuses_a_path_under_a_regular_file(tmp_path):
    (tmp_path / "afile").write_text("x")
    for kind in ("file", "dir"):
        assert refused(tmp_path / "afile" / "deeper" / "out.json", kind) == (
            f"{tmp_path / 'afile' / 'deeper' / 'out.json'}: cannot write there ({tmp_path / 'afile'} is a file, "
            "not a folder).")
    assert listing(tmp_path) == ["afile"]


def test_check_output_path_refuses_a_path_under_a_dangling_link(tmp_path):
    (tmp_path / "link").symlink_to(tmp_path / "nowhere")
    assert refused(tmp_path / "link" / "out.json") == (
        f"{tmp_path / 'link' / 'out.json'}: cannot write there ({tmp_path / 'link'} is a file, not a folder).")
    assert check_output_path(tmp_path / "link") == tmp_path / "link"  # the link itself can be replaced
    assert listing(tmp_path) == ["link"]


def test_check_output_path_refuses_a_folder_where_a_file_belongs_and_the_reverse(tmp_path):
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("x")
    assert refused(tmp_path / "adir", "file") == f"{tmp_path / 'adir'}: is a folder; expected a file to write."
    with pytest.raises(OutputError, match="expected a file to write"):
        check_output_path(tmp_path / "adir")  # a file is what is expected unless told otherwise
    assert refused(tmp_path / "afile", "dir") == f"{tmp_path / 'afile'}: is a file; expected a folder to write into."
    assert listing(tmp_path) == ["adir", "afile"] and listing(tmp_path / "adir") == []


def test_check_output_path_refuses_an_empty_path():
    assert refused("") == "an empty output path was given; expected a file or folder name."


def test_check_output_path_refuses_a_name_too_long_for_the_file_system(tmp_path):
    limit = os.pathconf(".", "PC_NAME_MAX")
    at_limit = tmp_path / ("a" * limit) / "out.json"
    assert check_output_path(at_limit) == at_limit
    long_name = "b" * (limit + 1)
    assert refused(tmp_path / long_name / "out.json") == (
        f"{tmp_path / ('b' * 24 + '...') / 'out.json'}: cannot write there (a name in it is too long for the file "
        f"system: {limit + 1} bytes, at most {limit}).")
    # only the names over the limit are shortened in the message; one exactly at the limit is shown whole
    assert refused(tmp_path / ("a" * limit) / long_name).startswith(f"{tmp_path / ('a' * limit) / ('b' * 24)}...:")
    # the limit counts bytes, not characters: two bytes per "é"
    wide = "é" * (limit // 2 + 1)
    assert f"{2 * len(wide)} bytes, at most {limit}" in refused(tmp_path / wide, "dir")
    assert listing(tmp_path) == []


@pytest.mark.parametrize("error", [OSError, ValueError])
def test_the_name_limit_falls_back_to_255_bytes_when_the_file_system_does_not_say(tmp_path, monkeypatch, error):
    asked = []

    def no_answer(folder, name):
        asked.append(name)
        raise error("cannot tell")

    monkeypatch.setattr(os, "pathconf", no_answer)
    assert check_output_path(tmp_path / ("c" * 255)) == tmp_path / ("c" * 255)
    assert refused(tmp_path / ("c" * 256)).endswith("(a name in it is too long for the file system: "
                                                    "256 bytes, at most 255).")
    assert asked and set(asked) == {"PC_NAME_MAX"}


def test_the_name_limit_is_the_one_the_file_system_gives(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # relative paths: every part of tmp_path itself may be longer than 10 bytes
    asked = []

    def pathconf(folder, name):
        asked.append(folder)
        return 10 if name == "PC_NAME_MAX" else 255

    monkeypatch.setattr(os, "pathconf", pathconf)
    assert check_output_path(Path("x") / ("d" * 10)) == Path("x") / ("d" * 10)
    assert refused("d" * 11) == "ddddddddddd...: cannot write there (a name in it is too long for the file system: " \
        "11 bytes, at most 10)."
    assert listing(tmp_path) == []
    assert asked and all(os.path.isdir(folder) for folder in asked)  # the limit of a folder that exists


def test_check_output_path_refuses_a_folder_that_is_not_writable(tmp_path, monkeypatch):
    # The tests may run as root, for whom every folder is writable: ask a stand-in for os.access instead.
    (tmp_path / "ro").mkdir()
    (tmp_path / "ro" / "f.json").write_text("x")
    asked = []

    def access(path, mode):
        asked.append((Path(path), mode))
        return Path(path) != tmp_path / "ro"

    monkeypatch.setattr(os, "access", access)
    for target, kind in ((tmp_path / "ro" / "new" / "out.json", "file"), (tmp_path / "ro", "dir"),
                         (tmp_path / "ro" / "f.json", "file")):
        asked.clear()
        assert refused(target, kind) == f"{target}: cannot write there ({tmp_path / 'ro'} is not writable)."
        assert asked == [(tmp_path / "ro", os.W_OK | os.X_OK)]
    assert check_output_path(tmp_path / "elsewhere.json") == tmp_path / "elsewhere.json"
    assert asked[-1] == (tmp_path, os.W_OK | os.X_OK)


def test_make_dirs_returns_what_it_made_and_removes_it_again_when_a_deeper_folder_fails(tmp_path, monkeypatch):
    made = make_dirs(tmp_path / "a" / "b")
    assert made == [tmp_path / "a", tmp_path / "a" / "b"] and make_dirs(tmp_path / "a" / "b") == []
    real_mkdir = os.mkdir

    def full_at_c(path, *a, **k):
        if Path(path).name == "c":
            raise OSError(28, "No space left on device")
        real_mkdir(path, *a, **k)

    monkeypatch.setattr(os, "mkdir", full_at_c)
    with pytest.raises(OutputError) as info:
        make_dirs(tmp_path / "x" / "y" / "c")
    assert str(info.value) == f"{tmp_path / 'x' / 'y' / 'c'}: cannot write there (no space left on the device)."
    assert listing(tmp_path) == ["a"]  # x/y were made on the way, then removed deepest first


def test_an_os_error_without_number_or_text_is_named_by_its_class():
    assert io_atomic.os_error_reason(OSError()) == "oserror"
    assert io_atomic.os_error_reason(PermissionError(13, "Permission denied")) == "permission denied"
