"""Checkpoints you can trust: atomic, checksummed, never unpickled; resume after SIGKILL."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from tiny_runs import TINY_BATCH, tiny_config

from casn_marl.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from casn_marl.training import train


def test_round_trip_and_format(tmp_path):
    state = {"w": torch.arange(5.0), "n": 3, "nested": {"s": "x", "l": [1, 2.5]}}
    path = save_checkpoint(tmp_path / "c.pt", state)
    assert path.read_bytes().startswith(b"casn-checkpoint 1 ")
    loaded = load_checkpoint(path)
    assert torch.equal(loaded["w"], state["w"]) and loaded["nested"] == state["nested"]
    assert not (tmp_path / "c.pt.tmp").exists()


@pytest.mark.parametrize("damage", ["flip", "truncate", "empty", "random", "header"])
def test_damaged_files_give_one_line_errors(tmp_path, damage):
    path = save_checkpoint(tmp_path / "c.pt", {"w": torch.randn(1000)})
    data = bytearray(path.read_bytes())
    if damage == "flip":
        data[-10] ^= 0xFF
        data[-200] ^= 0x01
    elif damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "empty":
        data = bytearray()
    elif damage == "random":
        data = bytearray(os.urandom(500))
    else:
        data = bytearray(b"casn-checkpoint 7 abc\n") + data.partition(b"\n")[2]
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    message = str(info.value)
    assert str(path) in message and "\n" not in message


class _Exploit:
    """Unpickling it would create a file: what a crafted checkpoint could do."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def test_a_crafted_pickle_never_runs(tmp_path):
    import hashlib
    import io

    marker = tmp_path / "pwned"
    buffer = io.BytesIO()
    torch.save({"w": torch.zeros(1), "evil": _Exploit(str(marker))}, buffer)
    payload = buffer.getvalue()
    header = b"casn-checkpoint 1 " + hashlib.sha256(payload).hexdigest().encode() + b"\n"
    (tmp_path / "c.pt").write_bytes(header + payload)  # a valid checksum, even
    with pytest.raises(CheckpointError, match="unreadable"):
        load_checkpoint(tmp_path / "c.pt")
    assert not marker.exists()


def test_run_directory_holds_no_pickle_to_load(tmp_path):
    """Every file a resume or an evaluation reads loads with weights_only (or is text)."""
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    out = tmp_path / "r"
    cfg = tiny_config("casn-dqn-q", frames=TINY_BATCH * 2)
    train(cfg, out, progress=False)
    state = load_checkpoint(out / "checkpoint.pt")
    # The replay lives once, inside the checkpoint: a fresh buffer loads every frame.
    replay = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.optim.buffer_size))
    replay.load_state_dict(state["replay"])
    assert len(replay) == min(state["log"]["frames"], cfg.optim.buffer_size) > 0
    load_checkpoint(out / "policy.pt")  # weights_only, as every checkpoint
    names = {p.relative_to(out).parts[0] for p in out.rglob("*")}
    assert names == {"checkpoint.pt", "config.json", "episodes.csv", "logs", "policy.pt"}
    assert not list(out.rglob("*.pkl"))


def test_corrupted_checkpoint_on_resume_is_one_line_from_the_cli(tmp_path, capsys):
    from casn_marl.cli import main

    out = tmp_path / "r"
    train(tiny_config("casn-ppo", frames=TINY_BATCH), out, progress=False)
    data = bytearray((out / "checkpoint.pt").read_bytes())
    data[-50] ^= 0x10
    data[-51] ^= 0x10
    (out / "checkpoint.pt").write_bytes(bytes(data))
    assert main(["train", "--resume", str(out), "--quiet", "--eval-episodes", "0"]) == 2
    err = capsys.readouterr().err
    assert "checksum mismatch" in err and len(err.strip().splitlines()) == 1


_KILLED_RUN = """
import sys, torch
sys.path.insert(0, {tests!r})
from tiny_runs import tiny_config
from casn_marl.training import train
train(tiny_config("casn-ppo", frames={frames}, checkpoint_every=2), {out!r}, progress=False)
"""


def _rows(path: Path) -> list[list[str]]:
    """episodes.csv without the wall-time column."""
    return [r.split(",")[:1] + r.split(",")[2:] for r in path.read_text().splitlines()]


@pytest.mark.slow
def test_resume_after_sigkill_loses_and_doubles_no_episode(tmp_path):
    frames = TINY_BATCH * 400  # far more than the run lives
    out = tmp_path / "killed"
    code = _KILLED_RUN.format(tests=str(Path(__file__).parents[1]), frames=frames, out=str(out))
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.time() + 120
        # Kill between two checkpoints: once rows exist beyond the checkpoint's.
        while time.time() < deadline:
            time.sleep(0.2)
            if (out / "checkpoint.pt").exists():
                saved = load_checkpoint(out / "checkpoint.pt")["log"]["episodes"]
                written = len((out / "episodes.csv").read_text().splitlines()) - 1
                if saved >= 4 and written > saved:
                    break
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    state = load_checkpoint(out / "checkpoint.pt")
    resume_frames = state["log"]["frames"] + TINY_BATCH * 4
    resumed = train(None, out, resume=True, progress=False, frames=resume_frames)
    straight = train(
        tiny_config("casn-ppo", frames=resume_frames, checkpoint_every=2),
        tmp_path / "straight",
        progress=False,
    )
    assert resumed.episodes == straight.episodes
    rows = _rows(out / "episodes.csv")
    assert rows == _rows(tmp_path / "straight" / "episodes.csv")
    assert [int(r[0]) for r in rows[1:]] == list(range(resumed.episodes))  # none lost, none twice
    # ... and the killed-and-resumed run ends with the uninterrupted run's weights, bit for bit.
    killed = load_checkpoint(out / "policy.pt")["state_dict"]
    whole = load_checkpoint(tmp_path / "straight" / "policy.pt")["state_dict"]
    assert killed.keys() == whole.keys()
    assert all(torch.equal(killed[k], whole[k]) for k in whole)


def _sealed(payload: bytes) -> bytes:
    """``payload`` behind a valid header: what anyone who recomputes the checksum writes."""
    import hashlib

    return b"casn-checkpoint 1 " + hashlib.sha256(payload).hexdigest().encode() + b"\n" + payload


def _deflated(payload: bytes, extra: int = 0) -> bytes:
    """``payload``'s archive rewritten with compressed entries (and ``extra`` zero bytes
    in one more entry): a few KB on disk that expand to ``extra`` bytes in memory."""
    import io
    import zipfile

    src = zipfile.ZipFile(io.BytesIO(payload))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        prefix = src.namelist()[0].split("/")[0]
        for name in src.namelist():
            dst.writestr(name, src.read(name))
        if extra:
            dst.writestr(f"{prefix}/data/bomb", bytes(extra))
    return out.getvalue()


def test_an_archive_that_would_expand_is_refused_before_loading(tmp_path):
    """A payload of compressed entries (torch.save writes stored ones) is refused before
    torch.load expands it, even behind a valid checksum."""
    import io

    buffer = io.BytesIO()
    torch.save({"w": torch.zeros(1000)}, buffer)
    bomb = _deflated(buffer.getvalue(), extra=32 << 20)
    assert len(bomb) < 1 << 20  # 32 MiB of zeros in well under 1 MiB
    (tmp_path / "c.pt").write_bytes(_sealed(bomb))
    with pytest.raises(CheckpointError, match=r"c\.pt: archive entry .* is compressed"):
        load_checkpoint(tmp_path / "c.pt")
