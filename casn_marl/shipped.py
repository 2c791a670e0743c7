"""The files shipped inside the package (``casn_marl/data``): curricula, trainer configs
and the paper's tables.

The defaults name them by relative paths (``curricula/density_5_to_10.toml``,
``trainers/trpo.toml``), as they stand in the repository, whose ``curricula`` and
``trainers/*.toml`` link to ``casn_marl/data``. :func:`shipped_file` finds them from any
directory and from a wheel install, and lets a user's own file of the same path win.
"""

from __future__ import annotations

from importlib import resources
from os import PathLike
from pathlib import Path

__all__ = ["DATA_DIR", "shipped_file"]

#: The package's data folder. A plain directory: the package is installed as files (its
#: pretrained weights are read by ``torch.load``), never imported from a zip.
DATA_DIR = Path(str(resources.files("casn_marl") / "data"))


def shipped_file(path: str | PathLike) -> Path:
    """``path`` if it exists or is absolute; else the shipped file of that relative path,
    if there is one; else ``path`` unchanged (for the caller's "not a file" error)."""
    p = Path(path)
    if p.exists() or p.is_absolute():
        return p
    shipped = DATA_DIR / p
    return shipped if shipped.is_file() else p
