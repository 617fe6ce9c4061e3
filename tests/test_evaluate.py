"""`comanip evaluate`: same episodes for every method, append-only results, resume."""

import json

from comanip.cli import main
from comanip.evaluate import evaluate, random_scenario


def test_random_scenarios_are_seeded_and_shared_across_noise():
    a, _ = random_scenario(3, 7, 0.5)
    b, _ = random_scenario(3, 7, 2.0)
    c, _ = random_scenario(3, 8, 0.5)
    assert a.leader.goal_um == b.leader.goal_um and a.seed == b.seed
    assert a.leader.goal_um != c.leader.goal_um
    assert b.sensor.samples == 50 and abs(b.sensor.reading_noise_mN - 2.0) < 0.05


def test_evaluate_writes_as_it_goes_and_resumes(tmp_path):
    rows = evaluate(episodes=2, noise=(0.5,), methods=("paper", "robust"), out=tmp_path, workers=1,
                    progress=False)
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 4 and {r["method"] for r in rows} == {"paper", "robust"}
    assert (tmp_path / "summary.csv").exists() and json.loads((tmp_path / "summary.json").read_text())
    assert (tmp_path / "summary.png").read_bytes()[:4] == b"\x89PNG"
    # a killed run: drop a line and cut another; --resume redoes only those
    (tmp_path / "episodes.jsonl").write_text("\n".join(lines[:2]) + "\n" + lines[2][:10])
    evaluate(episodes=2, noise=(0.5,), methods=("paper", "robust"), out=tmp_path, workers=1,
             progress=False, resume=True)
    recs = [json.loads(x) for x in (tmp_path / "episodes.jsonl").read_text().splitlines()
            if x.strip().endswith("}")]
    assert len({(r["index"], r["method"]) for r in recs}) == 4


def test_cli(tmp_path, capsys):
    assert main(["evaluate", "--episodes", "1", "--noise", "2", "--methods", "robust", "--guard",
                 "--workers", "1", "--out", str(tmp_path)]) == 0
    assert "robust" in capsys.readouterr().out
    assert main(["evaluate", "--methods", "nope", "--out", str(tmp_path)]) == 2


def test_resume_refuses_other_options(tmp_path):
    import pytest
    from comanip.evaluate import evaluate
    evaluate(episodes=1, noise=(0.05,), methods=("comparative",), seed=0, out=tmp_path, workers=1, progress=False)
    with pytest.raises(ValueError, match="seed"):
        evaluate(episodes=1, noise=(0.05,), methods=("comparative",), seed=1, out=tmp_path, workers=1,
                 progress=False, resume=True)
