"""A resumed run is the uninterrupted run, bit for bit: its weights, optimiser and env
states, and every byte of ``episodes.csv`` but the wall times, after stops at several
checkpoints, for the single and multi collectors."""

import pytest
import torch
from tiny_runs import TINY_BATCH, tiny_config

from casn_marl.checkpoint import load_checkpoint
from casn_marl.training import train
from casn_marl.training.episode_log import EpisodeLog
from casn_marl.training.rundir import RunDir

_MULTI = {"collector.backend": "multi", "collector.workers": 2}


def _csv_bytes(run) -> bytes:
    """``episodes.csv`` as bytes (line ends kept), without the wall-time column."""
    lines = (run / "episodes.csv").read_bytes().split(b"\n")
    return b"\n".join(b",".join(line.split(b",")[:1] + line.split(b",")[2:]) for line in lines)


def _differences(a, b, path="") -> list[str]:
    """Where two checkpoint states differ (the wall time, the configuration's budget and
    the main process's Python and NumPy RNGs, which no learner draws from, aside)."""
    if path in (".config", ".log.elapsed", ".rng.python", ".rng.numpy"):
        return []
    if isinstance(a, torch.Tensor):
        same = isinstance(b, torch.Tensor) and a.shape == b.shape and torch.equal(a, b)
        return [] if same else [path]
    if isinstance(a, dict):
        if set(a) != set(b):
            return [f"{path} keys"]
        return [d for k in a for d in _differences(a[k], b[k], f"{path}.{k}")]
    if isinstance(a, list | tuple):
        if len(a) != len(b):
            return [f"{path} length"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _differences(x, y, f"{path}[{i}]")]
    return [] if a == b else [path]


def _run(tmp_path, name, batches, workers, changes):
    frames = TINY_BATCH * workers * batches
    out = tmp_path / name
    train(tiny_config("casn-trpo", frames=frames, **changes), out, progress=False)
    return out, frames


@pytest.mark.slow
@pytest.mark.parametrize(
    "changes, stops, batches",
    [({}, (1, 2, 4), 6), (_MULTI, (1, 3), 5)],
    ids=["single", "multi"],
)
def test_a_resumed_run_is_the_uninterrupted_run_bit_for_bit(tmp_path, changes, stops, batches):
    workers = changes.get("collector.workers", 1)
    straight, frames = _run(tmp_path, "straight", batches, workers, changes)
    want = load_checkpoint(straight / "checkpoint.pt")
    for stop in stops:
        # Stopped by its budget right after batch `stop`'s checkpoint, then resumed.
        run, _ = _run(tmp_path, f"stopped-{stop}", stop, workers, changes)
        train(None, run, resume=True, progress=False, frames=frames)
        assert _differences(load_checkpoint(run / "checkpoint.pt"), want) == [], stop
        assert _csv_bytes(run) == _csv_bytes(straight), stop


def test_a_resume_keeps_the_csv_line_ends_and_bounds_what_it_reads(tmp_path):
    cfg = tiny_config("casn-trpo")
    run = RunDir.create(tmp_path / "run", cfg)
    EpisodeLog(run, progress=False)
    log = run.path / "episodes.csv"
    header = log.read_bytes()
    assert header.endswith(b"\r\n")  # csv's own line end
    log.write_bytes(header + b"0,1.0,x\r\n1,2.0,y\r\n2,3.0,torn")
    state = {"episodes": 1, "frames": 8, "elapsed": 2.0, "recent": EpisodeLog(
        RunDir.create(tmp_path / "other", cfg), progress=False).state_dict()["recent"]}  # fmt: skip
    EpisodeLog(run, progress=False, state=state)
    assert log.read_bytes() == header + b"0,1.0,x\r\n"  # bytes kept: no LF among CRLF
