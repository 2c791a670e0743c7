"""Run directories never get stuck: a run that stopped before its first checkpoint
starts again with --resume, a failing start leaves no directory, a finished run is not
trained again, and --resume refuses the options it would ignore."""

import sys

import pytest
from tiny_runs import TINY_BATCH, tiny_config

from casn_marl.cli import main
from casn_marl.training import train
from casn_marl.training.episode_log import EpisodeLog
from casn_marl.training.rundir import RunDir


def _rows(path):
    """episodes.csv's bytes without the wall-time column."""
    return [line.split(b",")[:1] + line.split(b",")[2:] for line in path.read_bytes().split(b"\n")]


def test_a_missing_logger_package_leaves_no_run_directory(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "tensorboard", None)  # import tensorboard fails
    out = tmp_path / "run"
    with pytest.raises(ValueError, match="'tensorboard' package"):
        train(tiny_config("casn-trpo", logger="tensorboard"), out, progress=False)
    assert not out.exists()


def test_a_run_killed_before_its_first_checkpoint_starts_again_on_resume(tmp_path, capsys):
    cfg = tiny_config("casn-trpo", frames=TINY_BATCH * 2)
    # What a SIGKILL before the first checkpoint leaves: config.json and some rows.
    out = tmp_path / "killed"
    log = EpisodeLog(RunDir.create(out, cfg), progress=False)
    log.file.write_bytes(log.file.read_bytes() + b"0,0.1,0,3,1,1,0,0,2.0,8,0.5\r\n1,0.2")
    assert not (out / "checkpoint.pt").exists()
    # Its --out says to resume it, and resuming does: from the start, as a new run would.
    assert main(["train", "--algo", "casn-trpo", "--out", str(out), "--quiet"]) == 2
    assert f"--resume {out}" in capsys.readouterr().err
    resumed = train(None, out, resume=True, progress=False)
    straight = train(cfg, tmp_path / "straight", progress=False)
    assert resumed.episodes == straight.episodes > 0
    assert _rows(out / "episodes.csv") == _rows(tmp_path / "straight" / "episodes.csv")
    assert (out / "checkpoint.pt").is_file() and (out / "policy.pt").is_file()


def test_a_finished_run_is_not_trained_again(tmp_path, capsys):
    out = tmp_path / "done"
    train(tiny_config("casn-trpo", frames=TINY_BATCH), out, progress=False)
    files = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    argv = ["train", "--resume", str(out), "--quiet", "--eval-episodes", "0"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "already finished" in err and len(err.strip().splitlines()) == 1
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == files
    # A larger budget trains on.
    assert main([*argv, "--frames", str(TINY_BATCH * 2)]) == 0


@pytest.mark.parametrize(
    "flag",
    [
        ["--set", "optim.value_lr=0.1"],
        ["--seed", "3"],
        ["--num-envs", "8"],
        ["--algo", "casn-ppo"],
        ["--config", "x.toml"],
        ["--device", "cpu"],
        ["--logger", "csv"],
        ["--out", "elsewhere"],
        ["--checkpoint-every", "2"],
        ["--curriculum", "none"],
        ["--n-humans", "3"],
        ["--max-humans", "5"],
        ["--imitation-episodes", "0"],
    ],
    ids=lambda f: f[0],
)
def test_resume_refuses_the_options_it_would_ignore(tmp_path, capsys, flag):
    argv = ["train", "--resume", str(tmp_path / "any"), "--quiet", *flag]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"casn: error: {flag[0]}:") and len(err.strip().splitlines()) == 1
    assert "Traceback" not in err
