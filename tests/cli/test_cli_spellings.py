"""One name per thing across ``casn``'s subcommands: ``--policy``, ``--cases``,
``--first-seed``, ``--human-policy`` and ``--device``; the old spellings still work and
warn; every subcommand's ``--help`` has a description and examples."""

from __future__ import annotations

import json

import pytest

from casn_marl.cli import build_parser, main

DEPRECATED = "casn: warning: {} is deprecated here; use {}"


def _summary(tmp_path, name, *argv):
    out = tmp_path / f"{name}.json"
    assert main(["evaluate", "--n-humans", "2", *argv, "--json", str(out)]) == 0
    return json.loads(out.read_text())


def test_evaluate_cases_and_its_old_spelling_episodes(tmp_path, capsys):
    new = _summary(tmp_path, "new", "--cases", "3")
    assert "warning" not in capsys.readouterr().err
    old = _summary(tmp_path, "old", "--episodes", "3")
    assert DEPRECATED.format("--episodes", "--cases") in capsys.readouterr().err
    assert old == new and new["episodes"] == 3
    # An error on the old spelling still exits 2: the warning, then one error line.
    assert main(["evaluate", "--episodes", "0"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == [DEPRECATED.format("--episodes", "--cases"), err[1]]
    assert err[1].startswith("casn: error: --cases: expected 1 or more test cases")


def _capture(monkeypatch, module, name):
    """Replace ``module.name`` by a recorder of its arguments (the command's work is not
    what these tests check)."""
    import importlib

    calls = []

    def record(*args, **kwargs):
        calls.append((args, kwargs))
        return "table" if name == "compare" else "episode.gif"

    monkeypatch.setattr(importlib.import_module(module), name, record)
    return calls


def test_render_policy_first_seed_and_their_old_spellings(monkeypatch, capsys):
    calls = _capture(monkeypatch, "casn_marl.render", "render_episode")
    argv = ["--n-humans", "3", "--human-policy", "linear", "--device", "cpu"]
    assert main(["render", "--policy", "pretrained:casn-trpo", "--first-seed", "1007", *argv]) == 0
    assert "warning" not in capsys.readouterr().err
    assert main(["render", "pretrained:casn-trpo", "--seed", "1007", *argv]) == 0
    err = capsys.readouterr().err
    assert DEPRECATED.format("--seed", "--first-seed") in err
    assert "positional robot policy of casn render is deprecated; use --policy" in err
    assert calls[0] == calls[1]
    args, kwargs = calls[0]
    assert args == ("pretrained:casn-trpo",)
    assert kwargs == dict(
        seed=1007, n_humans=3, out="episode.gif", human_policy="linear", device="cpu"
    )
    assert main(["render"]) == 0 and calls[-1][0] == ("orca",)  # the default robot
    assert main(["render", "orca", "--policy", "orca"]) == 2
    assert "--policy: give the robot policy once" in capsys.readouterr().err


def test_compare_policy_cases_and_their_old_spellings(monkeypatch, capsys):
    calls = _capture(monkeypatch, "casn_marl.compare", "compare")
    common = ["--human-policy", "static", "--device", "cpu", "--out", "x"]
    assert main(["compare", "--policy", "runs/a", "runs/b", "--cases", "7", *common]) == 0
    assert "warning" not in capsys.readouterr().err
    assert main(["compare", "runs/a", "runs/b", "--episodes", "7", *common]) == 0
    err = capsys.readouterr().err
    assert DEPRECATED.format("--episodes", "--cases") in err
    assert "positional robot policy of casn compare is deprecated; use --policy" in err
    assert calls[0] == calls[1]
    (runs,), kwargs = calls[0]
    assert runs == ["runs/a", "runs/b"]
    assert kwargs["episodes"] == 7 and kwargs["human_policy"] == "static"
    assert kwargs["device"] == "cpu" and kwargs["include_orca"]
    assert main(["compare"]) == 0 and calls[-1][0] == ([],)  # zero policies: ORCA's row


def test_ablate_cases_and_its_old_spelling(monkeypatch, capsys):
    import casn_marl.ablation as ablation

    seen = []
    monkeypatch.setattr(ablation, "ablate", lambda *args: seen.append(args) or [])
    for name in ("ablation_table", "write_csv", "plot_ablation"):
        monkeypatch.setattr(ablation, name, lambda *a: "")
    argv = ["ablate", "--human-policy", "orca", "--device", "cpu", "--out", "/tmp/casn-abl"]
    assert main([*argv, "--cases", "9"]) == 0
    assert main([*argv, "--episodes", "9"]) == 0
    assert DEPRECATED.format("--episodes", "--cases") in capsys.readouterr().err
    assert seen[0][:5] == seen[1][:5] == (["orca"], ["orca"], [10], 9, "cpu")


def test_train_human_policy_sets_the_runs_workers(tmp_path):
    from test_cli import TINY

    out = tmp_path / "linear"
    assert main(["train", *TINY, "--human-policy", "linear", "--out", str(out)]) == 0
    assert json.loads((out / "config.json").read_text())["env"]["human_policy"] == "linear"
    # A resumed run keeps its workers: the flag is refused, not ignored.
    assert main(["train", "--resume", str(out), "--human-policy", "orca", "--quiet"]) == 2


@pytest.mark.parametrize(
    "command", [["evaluate"], ["compare"], ["ablate"], ["render"], ["train"], ["train-default"]]
)
def test_every_device_is_checked_the_same_way(command, tmp_path, capsys):
    import torch

    out = ["--out", str(tmp_path / "o")] if command != ["evaluate"] else []
    assert main([*command, "--device", "gpu0", *out]) == 2
    err = capsys.readouterr().err
    assert err.startswith("casn: error: --device: 'gpu0' is not a torch device") and "\n" == err[-1]
    if not torch.cuda.is_available():
        assert main([*command, "--device", "cuda", *out]) == 2
        assert (
            "--device: 'cuda' asked for, but torch sees no CUDA device" in capsys.readouterr().err
        )
    assert not (tmp_path / "o").exists()


def test_every_subcommand_help_has_a_description_and_examples():
    import argparse

    (subs,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    assert len(subs.choices) == 6
    for name, sub in subs.choices.items():
        text = sub.format_help()
        assert sub.description and sub.description.split()[0][0].isupper(), name
        examples = text.split("\nexamples:\n", 1)[1].splitlines()
        assert examples and all(line.startswith(f"  casn {name}") for line in examples), name
        assert "`" not in text, name  # plain text, not Markdown
        # The description keeps its own lines (RawDescriptionHelpFormatter).
        assert sub.description.splitlines()[0] in text
