"""comanip.files: an interrupted write leaves the old file whole and no temporary behind."""

import os
import stat

import pytest

from comanip.files import atomic_path, write_text


def test_write_replaces_the_file(tmp_path):
    target = tmp_path / "a.json"
    target.write_text("old")
    write_text(target, "new")
    assert target.read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]


def test_an_exception_mid_write_keeps_the_old_file(tmp_path):
    target = tmp_path / "a.json"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002], ids=["022", "077", "002"])
def test_a_new_file_has_the_permissions_open_would_give_it(tmp_path, umask):
    """Not mkstemp's owner-only 0o600: a figure on a shared lab machine is for the group too."""
    old = os.umask(umask)
    try:
        write_text(tmp_path / "fig.json", "{}")
        plain = tmp_path / "plain"
        plain.write_text("")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "fig.json").stat().st_mode) == 0o666 & ~umask
    assert stat.S_IMODE(plain.stat().st_mode) == 0o666 & ~umask


def test_a_replaced_file_keeps_its_permissions(tmp_path):
    target = tmp_path / "tuned.toml"
    target.write_text("old")
    target.chmod(0o640)
    write_text(target, "new")
    assert stat.S_IMODE(target.stat().st_mode) == 0o640
    assert target.read_text() == "new"


def test_a_read_only_file_is_replaced_and_stays_read_only(tmp_path):
    """The target's mode is given to the new file after it is written, so a 0o444 file can be
    replaced (as before) and keeps its mode."""
    target = tmp_path / "tuned.toml"
    target.write_text("old")
    target.chmod(0o444)
    write_text(target, "new")
    assert target.read_text() == "new" and stat.S_IMODE(target.stat().st_mode) == 0o444
    assert [p.name for p in tmp_path.iterdir()] == ["tuned.toml"]
