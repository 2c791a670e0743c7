"""Crafted run files: what a resume or ``casn compare`` reads of a run directory is
checked, and a bad file is one line naming it (exit 2), never a hang, a flood of memory
or a traceback."""

import json
import os
import shutil
import threading

import pytest
import torch
from tiny_runs import TINY_BATCH, tiny_config

from casn_marl.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from casn_marl.cli import main
from casn_marl.training import train
from casn_marl.training.episode_log import MAX_ROW_BYTES


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A one-batch casn-trpo run."""
    out = tmp_path_factory.mktemp("runs") / "one"
    train(tiny_config("casn-trpo", frames=TINY_BATCH), out, progress=False)
    return out


@pytest.fixture
def run(finished, tmp_path):
    return shutil.copytree(finished, tmp_path / "run")


def _resume(run) -> None:
    train(None, run, resume=True, progress=False, frames=TINY_BATCH * 2, evaluate=False)


def _cli_resume(run, capsys) -> str:
    argv = ["train", "--resume", str(run), "--frames", str(TINY_BATCH * 2), "--quiet"]
    assert main([*argv, "--eval-episodes", "0"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_a_fifo_episode_log_is_refused_not_waited_on(run):
    log = run / "episodes.csv"
    log.unlink()
    os.mkfifo(log)
    stop = threading.Event()

    def unblock():  # a reader stuck on the FIFO (the defect) gets its end of file
        while not stop.wait(0.5):
            try:
                os.close(os.open(log, os.O_WRONLY | os.O_NONBLOCK))
            except OSError:  # no reader (yet): nothing waits on it
                continue

    threading.Thread(target=unblock, daemon=True).start()
    try:
        with pytest.raises(CheckpointError, match="not a regular file"):
            _resume(run)
    finally:
        stop.set()


def test_a_linked_or_endless_episode_log_is_refused(run):
    log = run / "episodes.csv"
    log.unlink()
    os.symlink("/dev/zero", log)
    with pytest.raises(CheckpointError, match="not a regular file"):
        _resume(run)
    log.unlink()
    log.write_bytes(b"episode" + b"0" * (MAX_ROW_BYTES * 4))  # no line end, ever
    with pytest.raises(CheckpointError, match=f"over {MAX_ROW_BYTES} bytes"):
        _resume(run)


def _rewrite(run, change) -> None:
    """Edit the checkpoint and save it with a valid checksum, as an attacker can."""
    state = load_checkpoint(run / "checkpoint.pt")
    change(state)
    save_checkpoint(run / "checkpoint.pt", state)


@pytest.mark.parametrize(
    "change, needle",
    [
        (lambda s: s.pop("actor"), "'actor'"),
        (lambda s: s.pop("rng"), "'rng'"),
        (lambda s: s.update(rng={"torch": torch.zeros(3)}), "rng"),
        (lambda s: next(iter(s["actor"].values())).fill_(float("nan")), "not finite"),
        (lambda s: s["log"].update(episodes=-5), "log.episodes"),
        (lambda s: s["log"].update(frames=1.5), "log.frames"),
    ],
    ids=["no-actor", "no-rng", "bad-rng", "nan-weights", "negative-episodes", "float-frames"],
)
def test_a_crafted_checkpoint_is_one_line_exit_2(run, capsys, change, needle):
    _rewrite(run, change)
    err = _cli_resume(run, capsys)
    assert needle in err and "checkpoint" in err, err


def _compare_argv(run, tmp_path) -> list[str]:
    """``casn compare`` of the tiny run alone, among its own (linear) workers."""
    out = str(tmp_path / "c")
    return ["compare", "--policy", str(run), "--cases", "1", "--human-policy", "linear",
            "--no-orca", "--out", out]  # fmt: skip


def _summary(episodes):
    keys = ("success_rate", "collision_rate", "timeout_rate", "nav_time")
    return {"episodes": episodes, **dict.fromkeys(keys, 0.5)}


@pytest.mark.parametrize(
    "eval_json, needle",
    [
        ("{not json", "not JSON"),
        ("[1, 2]", "expected an object"),
        (
            json.dumps({"5": dict(_summary(1), success_rate="high"), "10": _summary(1)}),
            "5.success_rate",
        ),
    ],
)
def test_compare_names_a_malformed_eval_json(run, tmp_path, capsys, eval_json, needle):
    (run / "eval.json").write_text(eval_json)
    assert main(_compare_argv(run, tmp_path)) == 2
    err = capsys.readouterr().err
    assert str(run / "eval.json") in err and needle in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "csv_text, needle",
    [("episode,wall_s\n0,1.0\n", "no discounted_return column"),
     ("episode,discounted_return\n0,1.0\n1,high\n", "row 3"),
     ("episode,discounted_return\n0\n", "row 2")],
)  # fmt: skip
def test_compare_names_a_malformed_episode_log(run, tmp_path, capsys, csv_text, needle):
    (run / "eval.json").write_text(json.dumps({"5": _summary(1), "10": _summary(1)}))
    (run / "episodes.csv").write_text(csv_text)
    assert main(_compare_argv(run, tmp_path)) == 2
    err = capsys.readouterr().err
    assert str(run / "episodes.csv") in err and needle in err, err


def test_the_episode_log_splits_collisions_and_a_resume_keeps_an_older_files_columns(tmp_path):
    from casn_marl.metrics import COLLISION_KEYS
    from casn_marl.training.episode_log import EpisodeLog

    # An untrained robot in the corridor, long enough to hit workers.
    run = tmp_path / "corridor"
    changes = {"env.world.layout": "corridor", "env.world.time_limit": 12.0}
    train(tiny_config("casn-trpo", frames=TINY_BATCH * 4, **changes), run, progress=False)
    log = run / "episodes.csv"
    lines = log.read_text().splitlines()
    header = lines[0].split(",")
    assert tuple(header) == EpisodeLog.COLUMNS and tuple(header[-3:]) == COLLISION_KEYS
    rows = [dict(zip(header, line.split(","), strict=True)) for line in lines[1:]]
    hits = {k: sum(int(r[k]) for r in rows) for k in COLLISION_KEYS}
    assert hits["collision_worker"] > 0, hits
    for r in rows:  # a collision is one of the kinds, and only a collision is one
        assert int(r["collision"]) == max(int(r[k]) for k in COLLISION_KEYS)

    # A run written before the split: its resumed rows keep its header's columns.
    old = [",".join(line.split(",")[:-3]) for line in lines]
    log.write_bytes(("\r\n".join(old) + "\r\n").encode())
    train(None, run, resume=True, progress=False, frames=TINY_BATCH * 6, evaluate=False)
    resumed = log.read_text().splitlines()
    assert resumed[: len(old)] == old and len(resumed) > len(old)
    assert all(len(line.split(",")) == len(header) - 3 for line in resumed)

    log.write_bytes(b"episode,seed,score\r\n" + b"".join(b"%d,0,0\r\n" % i for i in range(999)))
    with pytest.raises(CheckpointError, match="header 'episode,seed,score' is not an episode"):
        train(None, run, resume=True, progress=False, frames=TINY_BATCH * 8, evaluate=False)
