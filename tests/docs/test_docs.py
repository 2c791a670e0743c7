"""The documentation: its tutorials run and print what the pages say, and the site builds.

Each ``docs/tutorials/*.py`` runs as a subprocess with ``CASN_DOCS_FAST=1`` (small
budgets) and must end with an ``OK <name> ...`` line; the checks below read it. The pages
may only show Python that comes from those scripts (``--8<--`` includes), and
``mkdocs build --strict`` must pass (skipped where mkdocs is not installed).
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
TUTORIALS = DOCS / "tutorials"
SNIPPET = re.compile(r'^\s*--8<--\s+"(?P<path>[^":]+)(?::(?P<section>[\w-]+))?"\s*$', re.M)
FENCE = re.compile(
    r"^(?P<indent>[ \t]*)```(?P<lang>\w*)[^\n]*\n(?P<body>.*?)^(?P=indent)```", re.M | re.S
)
SUMMARY_COLUMNS = (
    "| model | avg_duration_s | success_rate | collision_rate | timeout_rate | "
    "violation_freq_small | violation_freq_medium | violation_freq_large | "
    "violation_dist_small | violation_dist_medium | violation_dist_large | episodes |"
)


def _env(out: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.update(CASN_DOCS_FAST="1", CASN_DOCS_OUT=str(out), MPLBACKEND="Agg")
    return env


def _run_tutorial(name: str, out: Path) -> tuple[str, dict[str, str]]:
    """Run ``docs/tutorials/<name>.py``; return its stdout and the fields of its OK line."""
    proc = subprocess.run(
        [sys.executable, str(TUTORIALS / f"{name}.py")],
        cwd=ROOT,
        env=_env(out),
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, f"{name}.py failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    last = proc.stdout.strip().splitlines()[-1]
    assert last.startswith(f"OK {name} "), f"{name}.py: unexpected last line {last!r}"
    fields = dict(item.split("=", 1) for item in last.split()[2:])
    return proc.stdout, fields


TESTED = (
    "quickstart",
    "model",
    "pettingzoo_usage",
    "ablations",
    "training",
    "curriculum",
    "marl",
    "mappo",
    "cotrain",
    "gym_vector",
    "crowds",
    "human_policies",
    "custom_layout",
)


def test_every_tutorial_is_tested():
    assert sorted(p.stem for p in TUTORIALS.glob("*.py")) == sorted(TESTED)


@pytest.mark.slow
def test_quickstart(tmp_path):
    stdout, ok = _run_tutorial("quickstart", tmp_path)
    assert "Discrete(81)" in stdout and "(5, 11)" in stdout
    assert ok["outcome"] in ("success", "collision", "timeout")
    assert 1 <= int(ok["steps"]) <= 97
    assert ok["frame"] == "480x480"
    png = Path(ok["png"])
    assert png.parent == tmp_path and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert int(ok["png_bytes"]) == png.stat().st_size > 10_000  # a drawn frame, not a blank
    gif = tmp_path / "quickstart.gif"
    assert gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    assert int(ok["gif_bytes"]) == gif.stat().st_size > 20_000  # several frames
    assert ok["straight"] == "collision"  # seed 1000: the blind workers walk into it


@pytest.mark.slow
def test_model(tmp_path):
    stdout, ok = _run_tutorial("model", tmp_path)
    assert ok["reward_worst"] == "-0.0375" and ok["reward_sum"] == "-0.0500"
    # The default reward="casn": f = 0.5, 1.5, 2.5 by type.
    assert ok["default_worst"] == "-0.1875" and ok["default_sum"] == "-0.2125"
    assert ok["avg_duration_s"] == "10.0" and ok["violation_freq_small"] == "0.10"
    assert ok["max_steps"] == "97"
    assert ok["episode"] in ("success", "collision", "timeout")
    assert len(ok["violation_steps"].split(",")) == 3  # small, medium, large
    if importlib.util.find_spec("casn_marl.torchrl") is not None:
        assert int(ok["torchrl_episodes"]) >= 8
    assert SUMMARY_COLUMNS in stdout
    assert "| example | 10.00 | 0.50 | 0.50 | 0.00 | 0.10 |" in stdout
    assert "NORMAL         small   0.2 m" in stdout and "IN_ACTIVITY    large   0.4 m" in stdout


@pytest.mark.slow
def test_pettingzoo_usage(tmp_path):
    stdout, ok = _run_tutorial("pettingzoo_usage", tmp_path)
    policies = ok["policies"].split(",")
    assert {"orca", "social_force", "constant_velocity", "linear", "static"} <= set(policies)
    steps = int(ok["no_policy_steps"])
    assert 1 <= steps <= 97 and int(ok["aec_turns"]) == 6 * (steps + 1)
    assert 1 <= int(ok["gym_steps"]) <= 97
    assert "every live worker needs an action" in stdout
    if importlib.util.find_spec("torchrl") is not None:
        assert ok["wrapper_groups"] == "robot,worker"


@pytest.mark.slow
def test_mappo(tmp_path):
    stdout, ok = _run_tutorial("mappo", tmp_path)
    assert int(ok["iterations"]) == 2 and ok["frame"] == "480x480"
    # every info entry averaged, all floats: the robot's step info (STEP_INFO_KEYS, the
    # equipment zone's two and the collision split's three: 12) less the two collisions
    # the worker has of its own (with a worker, with a vehicle), plus the worker's own
    # events (at_goal, arrived, three collisions, ended: 6)
    assert int(ok["info"]) == 12 - 2 + 6
    assert "{'agents': ['worker_0'" in stdout
    assert 0 <= float(ok["goal_rate"]) <= 1 and float(ok["random_goal_rate"]) < 0.1
    assert (tmp_path / "mappo_curve.png").stat().st_size > 1000
    # The full run's numbers, recorded on docs/mappo.md, meet the targets.
    page = (DOCS / "mappo.md").read_text()
    rate, trained, random = re.search(
        r"goal rate \*\*([0-9.]+)\*\*.*?collisions \*\*([0-9.]+)\*\* .*?random .*?"
        r"\*\*([0-9.]+)\*\*",
        page,
        re.S,
    ).groups()
    assert float(rate) >= 0.9
    assert 0 < float(trained) < float(random)  # fewer worker-worker collisions than random
    assert (DOCS / "assets" / "mappo_curve.png").exists()


@pytest.mark.slow
def test_cotrain(tmp_path):
    stdout, ok = _run_tutorial("cotrain", tmp_path)
    assert int(ok["iterations"]) == 2
    assert "{'robot': ['robot_0'], 'agents': ['worker_0'" in stdout
    assert "robot imitation:" in stdout
    for key in ("goal_rate", "robot_success", "robot_collision"):
        assert 0 <= float(ok[key]) <= 1, key
    assert float(ok["collisions"]) >= 0


@pytest.mark.slow
def test_gym_vector(tmp_path):
    stdout, ok = _run_tutorial("gym_vector", tmp_path)
    assert int(ok["episodes"]) > 0
    assert int(ok["started"]) == int(ok["distinct"]) > 4  # no sub-env replayed another's
    if importlib.util.find_spec("supersuit") is not None:
        assert int(ok["supersuit_agents"]) == 12
    assert "Box(-inf, inf, (66,), float32)" in stdout


@pytest.mark.slow
def test_ablations(tmp_path):
    stdout, ok = _run_tutorial("ablations", tmp_path)
    assert ok["episodes"] == "16" and ok["rows"] == "10"
    lines = stdout.splitlines()
    assert lines.count(SUMMARY_COLUMNS) == 3  # the table, the custom policy, static workers
    rows = [line for line in lines if re.match(r"^\| (ORCA robot|go straight) / \w+ \|", line)]
    names = [row.split("|")[1].strip() for row in rows]
    for robot in ("ORCA robot", "go straight"):
        for policy in ("orca", "social_force", "constant_velocity", "linear", "static"):
            assert f"{robot} / {policy}" in names
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert len(cells) == 12 and cells[-1] == "16"
    assert float(ok["orca_robot_orca_collision"]) > 0
    assert ok["orca_robot_static_collision"] == "0.00"
    assert ok["slow_carriers"] == "16" and ok["static_in_activity"] == "16"


@pytest.mark.slow
def test_training(tmp_path):
    stdout, ok = _run_tutorial("training", tmp_path)
    assert ok["batches"] == "4" and ok["frames"] == "1024"
    assert int(ok["finished"]) > 0
    assert re.search(r"^batch 3: loss [\d.]+, eps 0\.10", stdout, re.M)
    assert re.search(r"episodes: success [\d.]+, collision [\d.]+, violation freq s/m/l "
                     r"[\d.]+/[\d.]+/[\d.]+$", stdout, re.M)  # fmt: skip
    run_dir = Path(ok["run_dir"])
    assert run_dir.parent.parent == tmp_path
    assert ok["layout"] == "checkpoint.pt,config.json,episodes.csv,logs,policy.pt"
    assert (run_dir / "checkpoint.pt").read_bytes().startswith(b"casn-checkpoint 1 ")
    assert (run_dir / "logs" / "scalars").is_dir()
    assert int(ok["episodes"]) >= 16
    assert int(ok["resumed"]) >= int(ok["episodes"]) + 8
    assert ok["csv_rows"] == ok["resumed"]  # the resumed run appended to episodes.csv
    assert ok["algo"] == "casn-ppo" and ok["eval_episodes"] == "16"
    assert "['batches', 'collector', 'config', 'env', 'log', 'loss', 'optim', 'rng']" in stdout


@pytest.mark.slow
def test_curriculum(tmp_path):
    stdout, ok = _run_tutorial("curriculum", tmp_path)
    assert ok["batches"] == "8" and ok["stages"] == "3" and ok["final_stage"] == "2"
    assert ok["promotions"] == "2" and ok["reasons"] == "rule,max_frames"
    bad = tmp_path / "bad.toml"
    assert f"{bad}: stage 1 ('4 or 5 workers'): promote.sucess_rate: unknown metric" in stdout
    stages = [int(m) for m in re.findall(r"^batch \d+: .*stage now (\d)", stdout, re.M)]
    assert stages == sorted(stages) and stages[0] < stages[-1] == 2  # promoted, never back
    assert stdout.count("(promoted)") == 2
    assert "'curriculum/stage': 2.0" in stdout
    assert "DensityCurriculum('tutorial', stage=2/3, n_humans=(6, 7, 8))" in stdout
    assert "DensityCurriculum('density_5_to_10', stage=0/6, n_humans=(5,))" in stdout
    assert ok["paper_stages"] == "6"


@pytest.mark.slow
def test_marl(tmp_path):
    stdout, ok = _run_tutorial("marl", tmp_path)
    assert "{'robot': ['robot_0'], 'worker': ['worker_0', 'worker_1', 'worker_2', " in stdout
    for line in ("worker action (8, 5, 2)", "own (8, 5, 12)", "others (8, 5, 6, 5)",
                 "others_mask (8, 5, 6)", "worker mask (8, 5)", "worker reward (8, 5, 1)",
                 "worker done (8, 5, 1)"):  # fmt: skip
        assert line in stdout, line
    assert ok["same_rewards"] == "True" and ok["groups"] == "worker"
    assert ok["worker_steps"] == "1600"  # 8 envs x 40 steps x 5 workers, all active
    assert int(ok["orca_goals"]) > int(ok["learned_goals"])


@pytest.mark.slow
def test_crowds(tmp_path):
    stdout, ok = _run_tutorial("crowds", tmp_path)
    assert ok["records"] == "2" and ok["pettingzoo"] == "collision"
    assert ok["agents"] == "robot_0,worker_0,worker_1"  # two slots, one worker in the crowd
    assert "['robot_0', 'worker_0']\n" in stdout
    assert ok["casnenv_success"] == "1" and ok["casnenv_collision"] == "1"
    assert "| ORCA (given crowds) |" in stdout and "tensor([1000, 1001])" in stdout
    assert "crowds[1].robot: missing field(s) ['goal']" in stdout
    assert [line.split()[0] for line in stdout.splitlines() if line.startswith("100")] == [
        "1000",
        "1001",
    ]  # --per-episode: one line per crowd, in the file's order


@pytest.mark.slow
def test_human_policies(tmp_path):
    stdout, ok = _run_tutorial("human_policies", tmp_path)
    names = ok["names"].split(",")
    assert {"orca", "social_force", "constant_velocity", "linear", "static", "rvo2"} <= set(names)
    assert ok["trained"] == "hurried" and ok["evaluated"] == "10,5"
    assert "0 hurried\n" in stdout and "2 False\n" in stdout
    assert "| **casn-trpo-hurried** (10 workers) |" in stdout


@pytest.mark.slow
def test_custom_layout(tmp_path):
    stdout, ok = _run_tutorial("custom_layout", tmp_path)
    assert ok["name"] == "loading_bay" and ok["obstacles"] == "4"
    assert (
        f"{tmp_path / 'bad_bay.toml'}: obstacle[0].vertices: expected counter-clockwise" in stdout
    )
    outcomes = ok["outcomes"].split(",")
    assert len(outcomes) == 2 and set(outcomes) <= {"success", "collision", "timeout"}
    assert ok["frame"] == "480x480" and ok["episodes"] == "8" and ok["masked_rollout"] == "20"
    assert "torch.Size([4, 20, 1, 81]) True" in stdout
    assert (tmp_path / "loading_bay_frame.png").stat().st_size > 10_000  # a drawn frame
    assert (tmp_path / "loading_bay.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert SUMMARY_COLUMNS in stdout and "| ORCA robot, loading bay |" in stdout


def _cli_reference():
    spec = importlib.util.spec_from_file_location(
        "cli_reference", DOCS / "hooks" / "cli_reference.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_cli_reference_lists_every_option():
    """The generated page has a section per subcommand, naming each of its argparse
    options (every flag spelling) with its default."""
    import argparse

    from casn_marl.cli import build_parser

    hook = _cli_reference()
    page = (DOCS / "cli.md").read_text()
    assert hook.MARKER in page
    text = hook.on_page_markdown(page, None, None, None)
    assert hook.MARKER not in text
    parser = build_parser()
    subs = hook.subcommands(parser)
    assert set(subs) >= {"train", "evaluate", "compare", "render", "train-default"}
    sections = dict(re.findall(r"^## `casn ([\w-]+)`\n(.*?)(?=^## |\Z)", text, re.M | re.S))
    assert list(sections) == list(subs)
    for name, sub in subs.items():
        rows = [line for line in sections[name].splitlines() if line.startswith("| <code>")]
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            names = action.option_strings or [action.metavar or action.dest]
            row = [r for r in rows if re.match(rf"\| <code>{re.escape(names[0])}[ <]", r)]
            assert len(row) == 1, f"casn {name}: no row for {names}"
            cells = [c.strip() for c in row[0].strip("|").split("|")]
            assert all(n in cells[0] for n in names), (name, names)
            # A positional that may be left out (nargs "?" or "*") is not required.
            if action.required and action.nargs not in ("?", "*"):
                assert cells[1] == "required"
            elif not action.option_strings:
                assert cells[1] != "required", (name, names)
            elif action.default not in (None, False, [], argparse.SUPPRESS):
                assert cells[1] == f"<code>{action.default}</code>", (name, names, cells[1])
            for choice in action.choices or ():
                assert f"<code>{choice}</code>" in cells[2], (name, names, choice)
        assert len(rows) == len(
            [a for a in sub._actions if not isinstance(a, argparse._HelpAction)]
        )


def test_cli_reference_shows_positionals_that_may_be_left_out_as_optional():
    """argparse marks a ``nargs="*"`` positional without a default required; the page
    says it is not (zero are accepted), and a plain positional stays required."""
    import argparse

    hook = _cli_reference()
    parser = argparse.ArgumentParser(prog="casn")
    sub = parser.add_subparsers(dest="command").add_parser("toy", help="a toy")
    sub.add_argument("runs", nargs="*", help="zero or more")
    sub.add_argument("maybe", nargs="?", help="zero or one")
    sub.add_argument("needed", help="exactly one")
    assert sub._actions[1].required  # what argparse says of runs
    rows = {r.split("|")[1].strip(): r.split("|")[2].strip() for r in
            hook.reference(parser).splitlines() if r.startswith("| <code>")}  # fmt: skip
    assert rows["<code>runs ...</code>"] == "not set"
    assert rows["<code>maybe</code>"] == "not set"
    assert rows["<code>needed</code>"] == "required"


def test_train_help_names_each_algos_trainer_file():
    """``casn train --help`` says which trainers/*.toml each --algo reads by default."""
    from casn_marl.cli import build_parser
    from casn_marl.training.config import ALGORITHMS

    hook = _cli_reference()
    train = hook.subcommands(build_parser())["train"]
    (config,) = [a for a in train._actions if "--config" in a.option_strings]
    named = {}
    for learner, algos in re.findall(
        r"(\w+)\.toml for ([\w\s,-]+?)(?=, \w+\.toml|\)$)", config.help
    ):
        for algo in re.split(r",\s*|\s+and\s+", algos.strip()):
            named[algo] = learner
    assert named == {algo: learner for algo, (learner, _) in ALGORITHMS.items()}


@pytest.mark.slow
def test_readme_quickstart_runs(tmp_path):
    """The README's Python block runs, and the keys it says the first line prints are real."""
    readme = (ROOT / "README.md").read_text()
    quickstart = readme.split("## Quickstart", 1)[1]
    (code,) = re.findall(r"^```python\n(.*?)^```", quickstart.split("\n## ", 1)[0], re.M | re.S)
    script = tmp_path / "readme_quickstart.py"
    script.write_text(code)
    proc = subprocess.run(
        [sys.executable, str(script)],
        cwd=tmp_path,
        env=_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    first = proc.stdout.splitlines()[0]
    stated = re.search(r"The first line prints `(\[.*?\])`", " ".join(quickstart.split()))
    assert stated and first == stated[1].replace("[ ", "[")
    assert "'violation'" in first and "torch.Size([" in proc.stdout


def test_changelog_and_citation_name_the_current_versions():
    """Bumping CASN-v1, the checkpoint format or the package version needs an entry."""
    import tomllib

    from casn_marl.checkpoint import FORMAT_VERSION
    from casn_marl.gym_env import ENV_ID

    changelog = (ROOT / "CHANGELOG.md").read_text()
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert f"`{ENV_ID.split('/')[1]}`" in changelog and f"`{ENV_ID}`" in changelog
    assert f"`casn-checkpoint {FORMAT_VERSION}`" in changelog
    assert re.search(rf"^## .*{re.escape(version)}$", changelog, re.M)
    yaml = pytest.importorskip("yaml")
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert {"cff-version", "message", "title", "authors"} <= set(cff)
    assert cff["version"] == version
    paper = cff["preferred-citation"]
    title = " ".join(paper["title"].split())
    readme = " ".join((ROOT / "README.md").read_text().split())
    assert title in readme  # the BibTeX entry's title
    assert [a["family-names"] for a in paper["authors"]] == ["Kim", "Lee", "Murphy", "Ahn"]


def test_environment_cards_match_the_code():
    """The shapes and spaces the environment cards state are the views' own."""
    import gymnasium

    import casn_marl

    card = (DOCS / "environments.md").read_text()
    env = casn_marl.parallel_env(n_humans=5)
    robot, worker = env.observation_space("robot_0"), env.observation_space("worker_0")
    n, k = 5, robot["workers"].shape[1]
    assert k == 11 and "`k = 11`" in card
    assert str(env.action_space("robot_0")) == "Discrete(81)" and "`Discrete(81)`" in card
    assert str(env.action_space("worker_0")) in card  # Box(-1.0, 1.0, (2,), float32)
    cont = casn_marl.parallel_env(n_humans=5, robot_action="continuous")
    assert str(cont.action_space("robot_0")) in card
    assert robot["robot_state"].shape == (6,) and worker["own"].shape == (12,)
    assert worker["others"].shape == (n + 1, 5) and worker["others_mask"].shape == (n + 1,)
    assert "robot_state: Box((6,)), workers: Box((N, 11))" in card
    assert "own: Box((12,)), others: Box((N + 1, 5))" in card
    flat = casn_marl.parallel_env(n_humans=5, observation_mode="flat")
    r, w = flat.observation_space("robot_0").shape[0], flat.observation_space("worker_0").shape[0]
    assert (r, w) == (6 + n * (k + 1), 12 + (n + 1) * 6)
    assert f"`({r},)` at 5 workers" in card and f"`({w},)`" in card
    assert env.possible_agents == ["robot_0"] + [f"worker_{i}" for i in range(5)]
    assert env.metadata["name"] == "casn_v1" and env.metadata["render_fps"] == 4
    assert env.config.max_steps == 97 and "97 steps" in card
    assert gymnasium.spec("casn_marl/CASN-v1").max_episode_steps is None
    # The card's discomfort factors are every view's default, and the trainer files'.
    from casn_marl.config import DISCOMFORT_FACTORS
    from casn_marl.training.base import EnvConfig

    casn, uniform = DISCOMFORT_FACTORS["casn"], DISCOMFORT_FACTORS["uniform"]
    assert "`f_k` = " + ", ".join(map(str, casn)) + " by worker" in " ".join(card.split())
    assert f"`f` = {uniform[0]} for every" in " ".join(card.split()) and len(set(uniform)) == 1
    assert env.config.discomfort_factor == casn == tuple(EnvConfig().casn_discomfort_factor)
    gym = gymnasium.make("casn_marl/CASN-v1").unwrapped
    assert gym.config.discomfort_factor == casn
    assert casn_marl.parallel_env(reward="uniform").config.discomfort_factor == uniform
    if importlib.util.find_spec("torchrl") is not None:
        from casn_marl.torchrl import CASNEnv

        assert CASNEnv(2, n_humans=5, seed=0).config.max_humans == 10 and "default 10" in card
        tenv = CASNEnv(2, n_humans=5, max_humans=10, seed=0, workers_as_agents=True)
        shape = lambda key: list(tenv.full_observation_spec[key].shape)  # noqa: E731
        assert shape(("robot", "observation", "workers")) == [2, 1, 10, 11]
        assert shape(("worker", "observation", "others")) == [2, 10, 11, 5]
        assert list(tenv.full_action_spec["robot", "action"].shape) == [2, 1]
        assert list(tenv.full_action_spec["worker", "action"].shape) == [2, 10, 2]
        assert list(tenv.full_reward_spec["worker", "reward"].shape) == [2, 10, 1]
        assert list(tenv.full_done_spec["robot", "done"].shape) == [2, 1, 1]
    # every test the cards cite exists
    for path, name in re.findall(r"`(tests/\w+\.py)::(\w+)`", card):
        assert re.search(rf"^def {name}\(", (ROOT / path).read_text(), re.M), name
    for tail in re.findall(r", `::(\w+)`", card):
        assert any(re.search(rf"^def {tail}\(", t.read_text(), re.M)
                   for t in (ROOT / "tests").rglob("test_*.py")), tail  # fmt: skip


def _pages() -> list[Path]:
    return sorted(DOCS.rglob("*.md"))


def test_snippets_point_at_existing_sections():
    """Every ``--8<--`` include names a file, and a section marked in it (what mkdocs'
    check_paths also enforces, checked here without mkdocs)."""
    used: set[tuple[str, str | None]] = set()
    for page in _pages():
        for match in SNIPPET.finditer(page.read_text()):
            path, section = match["path"], match["section"]
            source = ROOT / path
            assert source.is_file(), f"{page.name}: includes a missing file {path}"
            if section:
                text = source.read_text()
                assert f"# --8<-- [start:{section}]" in text, f"{page.name}: {path}:{section}"
                assert f"# --8<-- [end:{section}]" in text, f"{page.name}: {path}:{section}"
            used.add((path, section))
    for script in TUTORIALS.glob("*.py"):
        path = script.relative_to(ROOT).as_posix()
        for section in re.findall(r"# --8<-- \[start:([\w-]+)\]", script.read_text()):
            assert (path, section) in used, f"{path}:{section} is not shown on any page"


def test_pages_show_only_tested_python():
    """A Python block on a page is an include from a tested script, nothing else."""
    for page in _pages():
        for fence in FENCE.finditer(page.read_text()):
            if fence["lang"] in ("python", "py", "pycon"):
                body = fence["body"].strip()
                assert SNIPPET.fullmatch(body), f"{page.name}: untested Python block:\n{body}"
                assert body.split('"')[1].startswith("docs/tutorials/"), page.name


def test_api_pages_cover_the_package():
    import casn_marl

    index = (DOCS / "api" / "casn_marl.md").read_text()
    missing = [name for name in casn_marl.__all__ if f"[`{name}`]" not in index]
    assert not missing, f"docs/api/casn_marl.md lacks {missing}"
    for page in (DOCS / "api").glob("*.md"):
        for module in re.findall(r"^::: ([\w.]+)", page.read_text(), re.M):
            importlib.import_module(module)


@pytest.mark.slow
def test_mkdocs_build_strict(tmp_path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("material")
    pytest.importorskip("mkdocstrings_handlers.python")
    site = tmp_path / "site"
    env = _env(tmp_path)
    env["NO_MKDOCS_2_WARNING"] = "1"  # mkdocs-material's banner, not a build warning
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(ROOT / "mkdocs.yml"),
         "-d", str(site)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-5000:]
    for page in ("index.html", "quickstart/index.html", "model/index.html",
                 "api/world_world/index.html", "api/casn_marl/index.html"):  # fmt: skip
        assert (site / page).is_file(), page
    quickstart = re.sub(r"<[^>]+>", "", (site / "quickstart" / "index.html").read_text())
    assert 'casn_marl.parallel_env(n_humans=5, render_mode="rgb_array")' in quickstart
    assert "--8&lt;--" not in quickstart and "[start:" not in quickstart  # markers stripped
    cli = re.sub(r"<[^>]+>", "", (site / "cli" / "index.html").read_text())
    for option in ("--n-humans", "--eval-episodes", "--imitation-episodes", "--no-orca"):
        assert option in cli, option  # the generated CLI reference
    assert "casn-cli-reference" not in cli
    for page in (site / "api").glob("*/index.html"):  # no reST "::" left on an API page
        assert not re.search(r"::\s*</p>", page.read_text()), page.parent.name
    world = (site / "api" / "world_world" / "index.html").read_text()
    assert 'id="casn_marl.world.world.CrowdWorld"' in world and ":class:" not in world
    for html in site.rglob("*.html"):  # offline: nothing loaded from elsewhere
        text = html.read_text()
        assert not re.search(r'<(script|link)[^>]+(src|href)="(https?:)?//', text), html
