"""Safe checkpoints: tensors and plain containers only, loaded with ``weights_only=True``.

A checkpoint is a directory: ``state.pt`` (model, optimiser, curriculum and RNG states as
tensors, numbers, strings, lists and dicts), ``meta.json`` (the run's configuration) and,
where a replay buffer is saved, ``replay/`` in TorchRL's own memmap format. Nothing is
ever unpickled: ``torch.load(..., weights_only=True)`` refuses arbitrary objects.
"""

from __future__ import annotations

import json
import os
import random
from pathlib import Path

import numpy as np
import torch

__all__ = ["save_checkpoint", "load_checkpoint", "rng_state", "set_rng_state"]


def rng_state() -> dict:
    """Python, NumPy and torch RNG states as tensors and plain lists."""
    np_state = np.random.get_state()
    py_state = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {
            "key": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "python": {"version": py_state[0], "state": list(py_state[1]), "gauss": py_state[2]},
    }


def set_rng_state(state: dict) -> None:
    """Restore what :func:`rng_state` captured."""
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(
        (
            "MT19937",
            n["key"].numpy().astype(np.uint32),
            n["pos"],
            n["has_gauss"],
            n["cached_gaussian"],
        )
    )
    p = state["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss"]))


def save_checkpoint(
    path: str | os.PathLike, state: dict, meta: dict | None = None, replay_buffer=None
) -> Path:
    """Write ``state`` (tensors and plain containers) and ``meta`` (JSON) to ``path/``.

    The write is atomic per file (written aside, then renamed), so an interrupted save
    never leaves a half-written checkpoint in place of a good one.
    """
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    tmp = path / "state.pt.tmp"
    torch.save(state, tmp)
    os.replace(tmp, path / "state.pt")
    if meta is not None:
        tmp = path / "meta.json.tmp"
        tmp.write_text(json.dumps(meta, indent=2, sort_keys=True, default=str))
        os.replace(tmp, path / "meta.json")
    if replay_buffer is not None:
        replay_buffer.dumps(path / "replay")
    return path


def load_checkpoint(path: str | os.PathLike, replay_buffer=None) -> tuple[dict, dict]:
    """Read a checkpoint written by :func:`save_checkpoint`: ``(state, meta)``.

    Raises:
        FileNotFoundError: ``path`` holds no ``state.pt``.
    """
    path = Path(path)
    if not (path / "state.pt").exists():
        raise FileNotFoundError(f"no checkpoint at {path} (missing state.pt)")
    state = torch.load(path / "state.pt", map_location="cpu", weights_only=True)
    meta = json.loads((path / "meta.json").read_text()) if (path / "meta.json").exists() else {}
    if replay_buffer is not None and (path / "replay").exists():
        replay_buffer.loads(path / "replay")
    return state, meta
