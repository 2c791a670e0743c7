"""The shipped files: the defaults load from a wheel install, outside the repository."""

import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from casn_marl.shipped import DATA_DIR, shipped_file

ROOT = Path(__file__).resolve().parents[2]


def test_repository_paths_are_the_shipped_files():
    """``curricula/NAME`` and ``trainers/NAME.toml`` in the checkout are the package's files
    (links), so editing one edits what a wheel ships."""
    for folder in ("curricula", "trainers"):
        shipped = sorted((DATA_DIR / folder).glob("*.toml"))
        assert shipped, folder
        for path in shipped:
            assert (ROOT / folder / path.name).samefile(path), path


def test_shipped_file_prefers_a_users_own_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert shipped_file("curricula/fixed_5.toml") == DATA_DIR / "curricula" / "fixed_5.toml"
    (tmp_path / "curricula").mkdir()
    (tmp_path / "curricula" / "fixed_5.toml").write_text("")
    assert shipped_file("curricula/fixed_5.toml") == Path("curricula/fixed_5.toml")
    assert shipped_file("curricula/no_such.toml") == Path("curricula/no_such.toml")


# Run in a fresh interpreter from an empty directory, with only the unpacked wheel on
# PYTHONPATH: every --algo's default trainer file and its curriculum, and a curriculum
# named on the command line as the docs write it.
_FROM_WHEEL = """
import json, sys
import casn_marl
from casn_marl.cli import _default_config
from casn_marl.curriculum import DensityCurriculum
from casn_marl.training.envs import load_curriculum
from casn_marl.training.config import ALGORITHMS, load_config

out = {"package": casn_marl.__file__, "algos": {}}
for algo in sorted(ALGORITHMS):
    path = _default_config(algo)
    curriculum = load_curriculum(load_config(path))
    out["algos"][algo] = [str(path), [list(s.counts) for s in curriculum.stages]]
fast = DensityCurriculum.from_file("curricula/density_5_to_10_fast.toml")
out["fast"] = [list(s.counts) for s in fast.stages]
print(json.dumps(out))
"""


@pytest.mark.slow
def test_defaults_load_from_a_wheel(tmp_path):
    # setuptools builds wheels itself (>= 70.1). Asked by distribution, not find_spec:
    # find_spec("pip") makes setuptools' distutils shim give up for the whole process,
    # and torch.compile's later import of setuptools then fails.
    for dist in ("setuptools", "pip"):
        try:
            importlib.metadata.distribution(dist)
        except importlib.metadata.PackageNotFoundError:
            pytest.skip(f"cannot build a wheel offline: {dist} is not installed")
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(
        ROOT / "casn_marl", src / "casn_marl", ignore=shutil.ignore_patterns("__pycache__")
    )
    # No build isolation and no index: the build uses this venv's setuptools, offline.
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation"]
        + ["--no-index", "-q", str(src), "-w", str(tmp_path / "dist")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert build.returncode == 0, build.stderr
    (wheel,) = (tmp_path / "dist").glob("casn_marl-*.whl")
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    # PYTHONPATH comes before the editable install's finder, which sits at the end of
    # sys.meta_path; the test checks that the wheel's package is the one imported.
    env = dict(os.environ, PYTHONPATH=str(site))
    run = subprocess.run(
        [sys.executable, "-c", _FROM_WHEEL],
        cwd=elsewhere,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    assert Path(out["package"]).is_relative_to(site)
    paper = [[n] for n in range(5, 11)]
    for algo, (path, stages) in out["algos"].items():
        assert Path(path).is_relative_to(site / "casn_marl" / "data" / "trainers"), algo
        assert stages == paper, algo
    assert out["fast"] == paper
