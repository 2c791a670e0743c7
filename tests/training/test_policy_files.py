"""``policy.pt`` files you can trust: checksummed as checkpoints are, their run record
validated as a trainer file is, their archive bounded before it is read; the shipped
pretrained files (which carry no checksum header) load by their SHA-256."""

import copy
import hashlib
import json
import os
import shutil

import pytest
import torch
from tiny_runs import TINY_BATCH, tiny_config

from casn_marl import config as crowd_config
from casn_marl.checkpoint import is_sealed, load_checkpoint, save_checkpoint
from casn_marl.robot_policies import (
    MAX_POLICY_BYTES,
    PRETRAINED_DIR,
    SHIPPED_POLICY_SHA256,
    load_policy,
    resolve_policy,
    seal_policy_file,
)
from casn_marl.training import train


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny PPO run's ``policy.pt``."""
    out = tmp_path_factory.mktemp("policy") / "r"
    train(tiny_config("casn-ppo", frames=TINY_BATCH), out, progress=False)
    return out / "policy.pt"


def _read(path):
    """A policy file's entries, whichever way it was written."""
    if is_sealed(path.read_bytes()):
        return load_checkpoint(path)
    return torch.load(path, weights_only=True)


def _craft(src, dst, **changes):
    """``src`` with ``changes`` applied to its entries, written the way ``src`` was (with
    a valid checksum where it has one: what anyone who recomputes it writes)."""
    blob = dict(_read(src), **changes)
    if is_sealed(src.read_bytes()):
        save_checkpoint(dst, blob)
    else:
        torch.save(blob, dst)
    return dst


def _flip_a_weight(src, dst):
    """``src`` with one bit of its first weight flipped, a single byte changed."""
    data = bytearray(src.read_bytes())
    weight = next(v for v in _read(src)["state_dict"].values() if v.is_floating_point())
    at = data.find(weight.numpy().tobytes())
    assert at > 0
    data[at + 2] ^= 0x01
    dst.write_bytes(bytes(data))
    return dst


def test_a_flipped_weight_byte_is_refused(trained, tmp_path):
    flipped = _flip_a_weight(trained, tmp_path / "flipped.pt")
    with pytest.raises(ValueError, match=r"flipped\.pt: .*checksum mismatch"):
        load_policy(flipped)


def test_a_shipped_policy_with_a_flipped_byte_is_refused(tmp_path):
    flipped = _flip_a_weight(PRETRAINED_DIR / "casn-trpo.pt", tmp_path / "casn-trpo.pt")
    with pytest.raises(ValueError, match=r"casn-trpo\.pt: .*no checksum header, and not a shipped"):
        load_policy(flipped)


def test_every_shipped_policy_is_known_by_its_digest_or_sealed_and_loads(tmp_path):
    shipped = sorted(p.name for p in PRETRAINED_DIR.glob("*.pt"))
    # The files from before checksummed policy files are known by their digest; a policy
    # shipped since is sealed (its own checksum header), as training writes it.
    assert set(SHIPPED_POLICY_SHA256) <= set(shipped)
    for name in shipped:
        data = (PRETRAINED_DIR / name).read_bytes()
        if name in SHIPPED_POLICY_SHA256:
            assert not is_sealed(data)
            assert hashlib.sha256(data).hexdigest() == SHIPPED_POLICY_SHA256[name], name
        else:
            assert is_sealed(data), name
        shutil.copy(PRETRAINED_DIR / name, tmp_path / name)  # the bytes count, not the place
        _, meta = load_policy(tmp_path / name)
        assert meta["learner"] in ("value", "sarl", "trpo")


def test_an_older_policy_without_a_checksum_is_refused_until_sealed(trained, tmp_path):
    old = tmp_path / "old.pt"
    torch.save(load_checkpoint(trained), old)  # how policy.pt was written before
    with pytest.raises(ValueError, match=r"old\.pt: .*no checksum header.*seal_policy_file"):
        load_policy(old)
    assert seal_policy_file(old) == old and is_sealed(old.read_bytes())
    actor, _ = load_policy(old)
    reference, _ = load_policy(trained)
    for (k, a), (_, b) in zip(actor.state_dict().items(), reference.state_dict().items()):
        assert torch.equal(a, b), k


def test_seal_policy_file_refuses_what_load_policy_refuses(trained, tmp_path):
    old = tmp_path / "old.pt"
    torch.save(dict(load_checkpoint(trained), learner="a3c"), old)
    before = old.read_bytes()
    with pytest.raises(ValueError, match="unknown learner 'a3c'"):
        seal_policy_file(old)
    assert old.read_bytes() == before


def _run_with(trained, change):
    run = json.loads(_read(trained)["run"])
    change(run)
    return json.dumps(run)


def _world(**fields):
    def change(run):
        run["env"]["world"].update(fields)

    return change


_BOUNDED = pytest.mark.skipif(
    not hasattr(crowd_config, "LIMITS"),
    reason="needs CrowdConfig's physical bounds (issue 38, defect 1/3: the inputs branch)",
)


@pytest.mark.parametrize(
    "changes, needle",
    [
        ({"run": {"env": [1]}}, r"run: env: expected a table"),
        ({"algo": 5}, r"algo: expected a name, got 5"),
        ({"algo": ["x"]}, r"algo: expected a name"),
        ({"observe_worker_type": "yes"}, r"observe_worker_type: expected true or false"),
        ({"action_frame": 3}, r"action_frame: expected 'world' or 'goal'"),
        ({"run": "[1, 2]"}, r"run: expected a JSON table"),
        ({"run": "{not json"}, r"run: expected a JSON table"),
        ({"run": _world(time_limit=-1.0)}, r"run: env\.world\.time_limit"),
        ({"run": _world(no_such_field=1)}, r"run: env\.world: unknown config field"),
        ({"run": {"learner": "dqn"}}, r"run: learner: 'dqn', but the file holds a 'ppo'"),
        ({"run": lambda run: run["optim"].update(lr=-1)}, r"run: optim\.lr"),
        pytest.param(
            {"run": _world(time_limit=1e308)}, r"run: env\.world\.time_limit", marks=_BOUNDED
        ),
    ],
)
def test_a_bad_policy_file_is_one_clear_error(trained, tmp_path, changes, needle):
    """What a policy file asks for is checked before anything runs (a world of
    ``time_limit = 1e308`` made ``casn evaluate`` play forever; ``run = {"env": [1]}``
    or ``algo = 5`` raised AttributeError)."""
    changes = copy.deepcopy(changes)
    if isinstance(changes.get("run"), dict):
        changes["run"] = json.dumps(changes["run"])
    elif callable(changes.get("run")):
        changes["run"] = _run_with(trained, changes["run"])
    bad = _craft(trained, tmp_path / "bad.pt", **changes)
    with pytest.raises(ValueError, match=r"^policy: .*bad\.pt: " + needle) as info:
        resolve_policy(str(bad))
    assert "\n" not in str(info.value)


def test_a_compressed_archive_is_refused_before_it_expands(trained, tmp_path):
    """A small file whose entries would expand in memory (torch.save stores them) is
    refused before torch.load reads it."""
    import io

    from test_checkpoint import _deflated, _sealed

    buffer = io.BytesIO()
    torch.save(_read(trained), buffer)
    bomb = _deflated(buffer.getvalue(), extra=32 << 20)
    (tmp_path / "bomb.pt").write_bytes(_sealed(bomb))
    (tmp_path / "old-bomb.pt").write_bytes(bomb)  # and without a header
    for name in ("bomb.pt", "old-bomb.pt"):
        with pytest.raises(ValueError, match=rf"{name}: not a casn-marl policy file"):
            load_policy(tmp_path / name)
    with pytest.raises(ValueError, match=r"bomb\.pt: .*archive entry .* is compressed"):
        load_policy(tmp_path / "bomb.pt")


def test_an_oversized_or_special_file_is_refused_unread(tmp_path):
    big = tmp_path / "big.pt"
    with open(big, "wb") as fh:
        fh.truncate(MAX_POLICY_BYTES + 1)  # sparse: nothing is written
    with pytest.raises(ValueError, match=r"big\.pt: .*policy files hold at most"):
        load_policy(big)
    fifo = tmp_path / "fifo.pt"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match=r"fifo\.pt: not a regular file"):
        load_policy(fifo)
