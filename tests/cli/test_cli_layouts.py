"""``--layout NAME|FILE`` on ``casn evaluate``, ``train``, ``render`` and ``compare``, and
crowd files that carry their layout."""

from __future__ import annotations

import json

import pytest

from casn_marl.cli import build_parser, main
from casn_marl.evaluation import evaluate_policy

TINY = ["--algo", "casn-trpo", "--frames", "32", "--num-envs", "4", "--imitation-episodes", "0",
        "--eval-episodes", "0", "--set", "collector.frames_per_batch=32", "--quiet",
        "--curriculum", "none", "--n-humans", "3", "--human-policy", "linear"]  # fmt: skip
#: One crowd of the corridor: the robot up the middle, a worker coming down.
CORRIDOR_CROWD = {
    "robot": {"position": [0.0, -4.0], "goal": [0.0, 4.0]},
    "workers": [{"position": [0.3, 3.0], "goal": [0.3, -3.0]}],
}


def _one_error_line(capsys, *parts: str) -> str:
    err = capsys.readouterr().err
    assert err.startswith("casn: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for part in parts:
        assert part in err, (part, err)
    return err


@pytest.mark.parametrize(
    "command",
    [["evaluate"], ["train", *TINY], ["render"], ["compare"]],
    ids=["evaluate", "train", "render", "compare"],
)
def test_a_bad_layout_exits_2_naming_layout_and_the_file(command, tmp_path, capsys):
    out = [] if command == ["evaluate"] else ["--out", str(tmp_path / "o")]
    if command == ["render"]:
        out = ["--out", str(tmp_path / "o.gif")]
    assert main([*command, "--layout", "atrium", *out]) == 2
    _one_error_line(capsys, "--layout: 'atrium' is neither a shipped layout")
    bad = tmp_path / "bad.toml"
    bad.write_text("[[obstacle]]\nkind = 'wall'\nvertices = [[0.0, 0.0]]\n")
    assert main([*command, "--layout", str(bad), *out]) == 2
    _one_error_line(capsys, f"--layout: {bad}: obstacle[0].vertices")
    assert not (tmp_path / "o").exists() and not (tmp_path / "o.gif").exists()


@pytest.mark.slow
def test_evaluate_layout_plays_that_site(tmp_path, capsys):
    args = ["--policy", "orca", "--n-humans", "3", "--cases", "6"]
    assert (
        main(["evaluate", *args, "--layout", "corridor", "--json", str(tmp_path / "c.json")]) == 0
    )
    assert "| ORCA (3 workers, layout corridor) |" in capsys.readouterr().out
    summary = json.loads((tmp_path / "c.json").read_text())
    _, expected, _ = evaluate_policy("orca", 3, 6, layout="corridor")
    assert summary == {k: expected[k] for k in summary}
    # The layout by its file: the same site, the same row.
    by_file = tmp_path / "f.json"
    argv = ["evaluate", *args, "--layout", "layouts/corridor.toml", "--json", str(by_file)]
    assert main(argv) == 0
    assert json.loads(by_file.read_text()) == summary
    # Without --layout: the open circle, another row.
    assert main(["evaluate", *args, "--json", str(tmp_path / "o.json")]) == 0
    assert json.loads((tmp_path / "o.json").read_text()) != summary


@pytest.mark.slow
def test_train_layout_sets_env_world_layout_and_resume_keeps_it(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", *TINY, "--layout", "corridor", "--out", str(out)]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["env"]["world"]["layout"] == "corridor"
    capsys.readouterr()
    # A resumed run refuses another layout, naming both, and accepts its own.
    assert main(["train", "--resume", str(out), "--layout", "room", "--quiet"]) == 2
    _one_error_line(capsys, "--layout: a resumed run keeps its layout 'corridor'", "'room'")
    argv = ["train", "--resume", str(out), "--layout", "layouts/corridor.toml", "--quiet"]
    assert main([*argv, "--frames", "64"]) == 0
    # --layout beside --set env.world: both reach the world.
    other = tmp_path / "other"
    argv = ["train", *TINY, "--layout", "room", "--set", "env.world.time_limit=5.0"]
    assert main([*argv, "--out", str(other)]) == 0
    world = json.loads((other / "config.json").read_text())["env"]["world"]
    assert world == {"layout": "room", "time_limit": 5.0}


def test_resume_refuses_a_layout_on_an_open_run(tmp_path, capsys):
    out = tmp_path / "open"
    assert main(["train", *TINY, "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["train", "--resume", str(out), "--layout", "site", "--quiet"]) == 2
    _one_error_line(capsys, "keeps its layout 'open'")


@pytest.mark.slow
def test_render_layout_draws_that_site(tmp_path, monkeypatch):
    from casn_marl import render

    seen = []
    real = render.render_frames
    monkeypatch.setattr(
        render, "render_frames", lambda h, cfg, *a: seen.append(cfg) or real(h, cfg, *a)
    )
    gif = tmp_path / "room.gif"
    argv = ["render", "--layout", "room", "--n-humans", "3", "--out", str(gif)]
    assert main(argv) == 0
    assert gif.stat().st_size > 0 and seen[0].layout == "room"


@pytest.mark.slow
def test_compare_layout_plays_every_policy_in_it(tmp_path, monkeypatch):
    from casn_marl import evaluation

    seen = []
    real = evaluation.evaluate_policy
    monkeypatch.setattr(
        evaluation,
        "evaluate_policy",
        lambda *a, **k: seen.append((a[0], a[1], k.get("layout"))) or real(*a, **k),
    )
    out = tmp_path / "cmp"
    assert main(["compare", "--cases", "3", "--layout", "corridor", "--out", str(out)]) == 0
    assert seen == [("orca", 5, "corridor"), ("orca", 10, "corridor")]
    table = (out / "compare.md").read_text()
    assert "### Table 2: low density (5 workers), layout corridor, 3 test cases" in table


def test_help_shows_layout_examples():
    import argparse

    (subs,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    for name in ("evaluate", "train", "render", "compare"):
        text = subs.choices[name].format_help()
        assert "--layout NAME|FILE" in text, name
        examples = text.split("\nexamples:\n", 1)[1]
        assert "--layout" in examples or "casn-site.toml" in examples, name


# -- crowd files with a layout -------------------------------------------------------------------
def _crowd_file(tmp_path, data, name="crowds.json"):
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


def test_a_crowd_file_plays_in_its_layout(tmp_path, capsys):
    path = _crowd_file(tmp_path, {"layout": "corridor", "crowds": [CORRIDOR_CROWD] * 2})
    assert main(["evaluate", "--crowds", str(path), "--json", str(tmp_path / "a.json")]) == 0
    assert "| ORCA (given crowds, layout corridor) |" in capsys.readouterr().out
    # Naming its layout again, by name or by file, is the same evaluation.
    argv = ["evaluate", "--crowds", str(path), "--layout", "layouts/corridor.toml"]
    assert main([*argv, "--json", str(tmp_path / "b.json")]) == 0
    assert (tmp_path / "a.json").read_text() == (tmp_path / "b.json").read_text()


def test_a_crowd_file_with_another_layout_is_refused_naming_both(tmp_path, capsys):
    path = _crowd_file(tmp_path, {"layout": "corridor", "crowds": [CORRIDOR_CROWD]})
    assert main(["evaluate", "--crowds", str(path), "--layout", "room"]) == 2
    _one_error_line(capsys, "--layout: 'room'", str(path), "'corridor'")
    # A plain list holds open-world crowds.
    plain = _crowd_file(tmp_path, [CORRIDOR_CROWD], "plain.json")
    assert main(["evaluate", "--crowds", str(plain), "--layout", "corridor"]) == 2
    _one_error_line(capsys, "--layout: 'corridor'", "'open'")


def test_a_crowd_starting_inside_a_wall_is_refused_naming_the_file_and_field(tmp_path, capsys):
    walled = json.loads(json.dumps(CORRIDOR_CROWD))
    walled["workers"][0]["position"] = [1.4, -0.4]  # inside the east wall, between two bays
    path = _crowd_file(tmp_path, {"layout": "corridor", "crowds": [CORRIDOR_CROWD, walled]})
    assert main(["evaluate", "--crowds", str(path)]) == 2
    _one_error_line(
        capsys, f"{path}: crowds[1].workers[0].position: [1.4, -0.4] lies inside an obstacle"
    )
