"""Files written whole or not at all (wavejax.io): the permissions of what is written, no temporary file
left after a write or a failed one, the old file kept when a write fails, hashes, and the output-path
checks' one-line errors."""

import hashlib
import os

import pytest

from wavejax import io as wio


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_files_are_written_whole_and_readable_by_others(tmp_path):
    wio.write_json(tmp_path / "a.json", {"x": 1})
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o644 & ~_umask()
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]  # no temporary file left


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary_file(tmp_path):
    """A writer that raises part way (as Ctrl-C does) leaves the file as it was, nothing beside it, and no
    write in progress; a new folder on the path is made; the hash is the bytes' SHA-256."""
    path = tmp_path / "sub" / "b.txt"
    wio.write_text(path, "old")

    def half(f):
        f.write(b"new, half of it")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        wio.atomic_write(path, half)
    assert path.read_text() == "old"
    assert [p.name for p in path.parent.iterdir()] == ["b.txt"] and not wio.IN_PROGRESS
    wio.write_text(path, "new")
    assert path.read_text() == "new" and [p.name for p in path.parent.iterdir()] == ["b.txt"]
    assert wio.sha256(path) == hashlib.sha256(b"new").hexdigest()


def test_output_paths_are_refused_with_one_line_naming_the_field(tmp_path):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    cases = [
        (lambda: wio.check_output_file(tmp_path, "json"), f"json = '{tmp_path}' is a folder; give a file path"),
        (lambda: wio.check_output_file(a_file / "r.json", "json"), f"'{a_file}' is a file, not a folder"),
        (lambda: wio.check_output_dir(a_file, "out"), f"out = '{a_file}' is a file; give a folder"),
        (lambda: wio.check_output_dir(a_file / "deeper" / "run", "out"), f"'{a_file}' is a file, not a folder"),
    ]
    for check, message in cases:
        with pytest.raises(ValueError) as e:
            check()
        assert message in str(e.value) and "\n" not in str(e.value), str(e.value)
    # paths that do not exist yet under a writable folder are fine, and nothing is made for them
    assert wio.check_output_dir(tmp_path / "new" / "run", "out") == tmp_path / "new" / "run"
    assert wio.check_output_file(tmp_path / "new" / "r.json", "json") == tmp_path / "new" / "r.json"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]
    if os.geteuid() != 0:  # root may write anywhere
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o555)
        with pytest.raises(ValueError, match=f"out = '{locked / 'run'}': '{locked}' is not writable"):
            wio.check_output_dir(locked / "run", "out")
