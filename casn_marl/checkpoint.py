"""Safe checkpoints: one checksummed file of tensors and plain containers.

A checkpoint is a single file, written aside and renamed into place (atomic as a whole):
a header line ``casn-checkpoint 1 <sha256 of the payload>`` and the payload, what
``torch.save`` writes of a dict of tensors, numbers, strings, lists and dicts. Loading
checks the checksum first and then reads the payload with ``torch.load(...,
weights_only=True)``, which refuses any object that is not such data, so no file in a run
directory can run code when loaded. Replay buffers enter the state through TorchRL's own
``state_dict()`` (tensors and plain containers), never through its pickling
``dumps``/``loads``. ``policy.pt`` files are written the same way
(:func:`casn_marl.robot_policies.save_policy`).

Before ``torch.load`` sees the payload, the archive's declared sizes are bounded: every
entry must be stored (``torch.save`` never compresses), and together they cannot exceed
the payload, so a small file cannot expand into a large one in memory.
"""

from __future__ import annotations

import hashlib
import io
import os
import random
import zipfile
from pathlib import Path

import numpy as np
import torch

__all__ = [
    "CheckpointError",
    "save_checkpoint",
    "load_checkpoint",
    "is_sealed",
    "unseal",
    "load_payload",
    "rng_state",
    "set_rng_state",
    "FORMAT_VERSION",
]

#: The checkpoint format's version (the header's second word).
FORMAT_VERSION = 1
_MAGIC = b"casn-checkpoint"


class CheckpointError(ValueError):
    """A checkpoint or policy file that is missing, truncated, corrupted or not ours."""


def rng_state() -> dict:
    """Python, NumPy, torch (and CUDA, where there is one) RNG states as tensors and
    plain lists."""
    np_state = np.random.get_state()
    py_state = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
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
    if state.get("cuda") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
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


def save_checkpoint(path: str | os.PathLike, state: dict) -> Path:
    """Write ``state`` to ``path`` atomically, with its checksum.

    The bytes go to ``path.tmp``, are flushed to disk, then renamed over ``path``: a crash
    at any moment leaves either the previous checkpoint or the new one, never a mix.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    torch.save(state, buffer)
    payload = buffer.getvalue()
    header = b"%s %d %s\n" % (_MAGIC, FORMAT_VERSION, hashlib.sha256(payload).hexdigest().encode())
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(header)
        fh.write(payload)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | os.PathLike) -> dict:
    """Read a file written by :func:`save_checkpoint`.

    Raises:
        CheckpointError: one line naming the file: missing, not a checkpoint, another
            format version, truncated or corrupted (checksum mismatch), an archive that
            would expand beyond its size, or holding anything but tensors and plain
            containers.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no checkpoint file")
    try:
        return load_payload(unseal(path.read_bytes()))
    except CheckpointError as exc:
        raise CheckpointError(f"{path}: {exc}") from None


def is_sealed(data: bytes) -> bool:
    """Whether ``data`` starts with a checkpoint header (a checksummed file)."""
    return data.startswith(_MAGIC + b" ")


def unseal(data: bytes) -> bytes:
    """The payload of a file written by :func:`save_checkpoint`, its checksum verified.

    Raises:
        CheckpointError: the reason, without the file's name: no header, another format
            version, or a checksum mismatch (truncated or corrupted).
    """
    header, sep, payload = data.partition(b"\n")
    words = header.split(b" ")
    if not sep or len(words) != 3 or words[0] != _MAGIC:
        raise CheckpointError("not a casn-marl checkpoint")
    if words[1] != str(FORMAT_VERSION).encode():
        raise CheckpointError(
            f"checkpoint format {words[1].decode(errors='replace')}, "
            f"this casn-marl reads {FORMAT_VERSION}"
        )
    if hashlib.sha256(payload).hexdigest().encode() != words[2]:
        raise CheckpointError("checksum mismatch: the file is truncated or corrupted")
    return payload


def load_payload(payload: bytes):
    """``torch.load(..., weights_only=True)`` of what ``torch.save`` wrote, once its
    archive is known not to expand (every entry stored, their sizes within the payload).

    Raises:
        CheckpointError: the reason, without the file's name.
    """
    _check_archive(payload)
    try:
        return torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
    except Exception as exc:  # weights_only refusals and malformed payloads alike
        raise CheckpointError(f"unreadable checkpoint ({type(exc).__name__})") from None


def _check_archive(payload: bytes) -> None:
    """Refuse an archive whose entries would take more memory than the payload does."""
    try:
        entries = zipfile.ZipFile(io.BytesIO(payload)).infolist()
    except (zipfile.BadZipFile, ValueError, OSError):  # torch.save writes zip archives only
        raise CheckpointError("unreadable checkpoint (not a torch archive)") from None
    for entry in entries:
        if entry.compress_type != zipfile.ZIP_STORED:
            raise CheckpointError(
                f"archive entry {entry.filename!r} is compressed; torch.save stores its "
                "entries, so this file was not written by casn-marl"
            )
    declared = sum(entry.file_size for entry in entries)
    if declared > len(payload):
        raise CheckpointError(
            f"archive entries declare {declared} bytes, more than the {len(payload)} "
            "bytes of the file"
        )
