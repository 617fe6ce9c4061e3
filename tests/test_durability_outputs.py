"""Outputs of `comanip paper` and `comanip tune` are replaced whole or not at all."""

from __future__ import annotations

from pathlib import Path

import pytest

import comanip.figures
import comanip.tune
from comanip.commands.paper import run_paper
from comanip.config import ConfigError
from comanip.scenarios import load_scenario


def test_paper_that_fails_while_writing_leaves_the_old_files_whole(tmp_path, monkeypatch):
    (tmp_path / "fig7.png").write_bytes(b"the old figure")

    def cut_short(proposed, comparative, out_dir, dpi=110):
        (Path(out_dir) / "fig7.png").write_bytes(b"\x89PNG half")
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(comanip.figures, "save_paper_figures", cut_short)
    with pytest.raises(OSError):
        run_paper(load_scenario("paper").with_overrides(max_steps=60), out=tmp_path)
    assert (tmp_path / "fig7.png").read_bytes() == b"the old figure"
    assert [p.name for p in tmp_path.iterdir()] == ["fig7.png"]          # nothing half-written, no temporaries


def test_tune_keeps_the_old_parameter_file_if_the_new_one_does_not_read_back(tmp_path, monkeypatch):
    out = tmp_path / "best.toml"
    out.write_text("# the old parameters\n")
    real = comanip.tune.load_params

    def refuse_files(source=None):
        if isinstance(source, (str, Path)):
            raise ConfigError(f"{source}: unreadable")
        return real(source)
    monkeypatch.setattr(comanip.tune, "load_params", refuse_files)
    with pytest.raises(ConfigError):
        comanip.tune.tune(trials=1, storage=None, n_random=0, max_steps=50, workers=1, out=out, progress=False)
    assert out.read_text() == "# the old parameters\n"
    assert [p.name for p in tmp_path.iterdir()] == ["best.toml"]
