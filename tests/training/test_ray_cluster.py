"""Which Ray cluster a run joins: only one its command line names (never one a checkpoint
names: a checksum detects damage, not intent, and Ray exchanges pickles), and an address
where nothing answers fails within seconds. Every address here is on 127.0.0.1."""

import json
import socket
import time

import pytest
from tiny_runs import TINY_BATCH, tiny_config

from casn_marl.checkpoint import load_checkpoint, save_checkpoint
from casn_marl.cli import main
from casn_marl.training import train
from casn_marl.training.collectors import RAY_PROBE_TIMEOUT_S

ray = pytest.importorskip("ray")


def _closed_port() -> int:
    """A port on 127.0.0.1 that nothing listens on."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def listening():
    """A port on 127.0.0.1 that accepts connections (and is no Ray cluster)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield s.getsockname()[1]


@pytest.fixture
def inits(monkeypatch):
    """The addresses ``ray.init`` is asked to join; each call then fails as an unreachable
    cluster does, so no test connects anywhere."""
    calls = []

    def init(address=None, **kwargs):
        calls.append(address)
        raise ConnectionError(f"no cluster at {address}")

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", init)
    return calls


def _run_pointed_at(tmp_path, address):
    """A stopped single-collector run whose checkpoint was rewritten, checksum recomputed,
    to collect on 2 Ray actors of the cluster at ``address``."""
    out = tmp_path / "r"
    train(tiny_config("casn-ppo", frames=TINY_BATCH), out, progress=False)
    state = load_checkpoint(out / "checkpoint.pt")
    config = json.loads(state["config"])
    config["collector"].update(backend="ray", workers=2, ray_address=address)
    save_checkpoint(out / "checkpoint.pt", dict(state, config=json.dumps(config)))
    return out


def _resume(out, *argv):
    argv = ["train", "--resume", str(out), "--frames", str(4 * TINY_BATCH), "--quiet", *argv]
    return main([*argv, "--eval-episodes", "0"])


def test_a_resumed_run_never_joins_the_cluster_its_checkpoint_names(
    tmp_path, capsys, inits, listening
):
    out = _run_pointed_at(tmp_path, f"127.0.0.1:{listening}")
    before = (out / "checkpoint.pt").read_bytes()
    assert _resume(out) == 2
    err = capsys.readouterr().err
    assert "--ray-address" in err and "Traceback" not in err and len(err.splitlines()) == 1
    assert inits == []  # nothing was joined
    assert (out / "checkpoint.pt").read_bytes() == before


def test_a_resumed_run_joins_the_cluster_its_command_line_names(tmp_path, capsys, inits, listening):
    out = _run_pointed_at(tmp_path, "auto")
    mine = f"127.0.0.1:{listening}"
    assert _resume(out, "--ray-address", mine) == 2  # the fake cluster refuses
    assert inits == [mine]
    assert f"collector.ray_address: {mine!r}" in capsys.readouterr().err


def test_an_unreachable_ray_address_fails_within_seconds_naming_it(tmp_path, capsys, inits):
    address = f"127.0.0.1:{_closed_port()}"
    out = tmp_path / "run"
    argv = ["--collector", "ray", "--collector-workers", "2", "--ray-address", address]
    t0 = time.monotonic()
    code = main(["train", "--algo", "casn-ppo", "--out", str(out), "--quiet", *argv])
    elapsed = time.monotonic() - t0
    err = capsys.readouterr().err
    assert code == 2 and f"collector.ray_address: {address!r}: no Ray cluster answers" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert inits == []  # ray.init, which waits minutes there, is not reached
    assert elapsed < 10 * RAY_PROBE_TIMEOUT_S
    assert not out.exists()
