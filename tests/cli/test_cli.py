"""``casn train``'s crowd flags: --n-humans with and without --curriculum none."""

from __future__ import annotations

import json

import pytest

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


def test_ablate_plays_each_pair_on_the_same_cases_as_evaluate(tmp_path, capsys):
    import csv

    out = tmp_path / "abl"
    args = ["--policy", "orca", "--human-policy", "orca", "static", "--n-humans", "3"]
    assert main(["ablate", *args, "--cases", "4", "--out", str(out)]) == 0
    table = capsys.readouterr().out
    assert "| orca / orca (3 workers) |" in table and "| orca / static (3 workers) |" in table
    rows = list(csv.DictReader((out / "ablation.csv").open()))
    assert [(r["human_policy"], r["n_humans"]) for r in rows] == [("orca", "3"), ("static", "3")]
    assert (out / "ablation.md").read_text().strip() == table.strip()
    assert (out / "ablation.png").stat().st_size > 0
    # Each row is what `casn evaluate` gives for that pair.
    for row in rows:
        ev = tmp_path / f"{row['human_policy']}.json"
        evaluate = ["--n-humans", "3", "--cases", "4", "--human-policy", row["human_policy"]]
        assert main(["evaluate", *evaluate, "--json", str(ev)]) == 0
        summary = json.loads(ev.read_text())
        assert float(row["success_rate"]) == summary["success_rate"]
        assert float(row["violation_freq_large"]) == summary["violation_freq_large"]


def test_ablate_names_a_bad_worker_policy_before_it_runs(tmp_path, capsys):
    assert main(["ablate", "--human-policy", "orca", "walkers", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--human-policy: unknown ['walkers']" in err
    assert not (tmp_path / "ablation.md").exists()


def test_every_evaluating_command_takes_threads(tmp_path, capsys):
    import torch

    before = torch.get_num_threads()
    try:
        for command in (
            ["evaluate"],
            ["ablate", "--out", str(tmp_path)],
            ["compare"],
            ["render", "--policy", "orca"],
        ):
            assert main([*command, "--threads", "0"]) == 2
            assert "--threads: expected a positive count, got 0" in capsys.readouterr().err
        torch.set_num_threads(2)
        assert main(["evaluate", "--cases", "2", "--n-humans", "2", "--threads", "1"]) == 0
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_train_without_algo_runs_what_make_train_runs(monkeypatch, tmp_path):
    import casn_marl.training
    from casn_marl.cli import build_parser

    class Ran(BaseException):  # main() reports every Exception
        pass

    def spy(cfg, out, **kwargs):
        raise Ran(cfg)

    monkeypatch.setattr(casn_marl.training, "train", spy)
    with pytest.raises(Ran) as ran:
        main(["train", "--out", str(tmp_path / "run"), "--quiet"])
    cfg = ran.value.args[0]
    assert (cfg.learner, cfg.reward, cfg.algo) == ("trpo", "casn", "casn-trpo")
    assert build_parser().parse_args(["train-default"]).algo == cfg.algo
