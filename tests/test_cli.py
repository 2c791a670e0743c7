"""``casn train``'s crowd flags: --n-humans with and without --curriculum none."""

from __future__ import annotations

import json

from casn_marl.cli import main

TINY = ["--algo", "casn-trpo", "--frames", "32", "--num-envs", "4", "--imitation-episodes", "0",
        "--eval-episodes", "0", "--set", "collector.frames_per_batch=32", "--quiet"]  # fmt: skip


def test_n_humans_sets_the_crowd_with_curriculum_none(tmp_path, capsys):
    out = tmp_path / "fixed"
    assert main(["train", *TINY, "--curriculum", "none", "--n-humans", "7", "--out", str(out)]) == 0
    env = json.loads((out / "config.json").read_text())["env"]
    assert env["curriculum"] is None and env["n_humans"] == 7
    assert "warning" not in capsys.readouterr().err


def test_n_humans_without_curriculum_none_is_ignored_with_a_warning(tmp_path, capsys):
    out = tmp_path / "curriculum"
    assert main(["train", *TINY, "--n-humans", "7", "--out", str(out)]) == 0
    env = json.loads((out / "config.json").read_text())["env"]
    assert env["curriculum"] == "curricula/density_5_to_10.toml" and env["n_humans"] == 5
    err = capsys.readouterr().err
    assert "casn: warning: --n-humans is read only with --curriculum none; ignored" in err
