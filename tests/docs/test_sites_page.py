"""The "Construction sites" page: it documents every layout field and kind, shows every
shipped layout, and its example errors are the loader's own."""

from __future__ import annotations

import importlib
import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

from casn_marl import layouts
from casn_marl.layouts import OBSTACLE_KINDS, WORKER_TYPE_NAMES, available_layouts

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "sites.md"


def _loader_modules() -> list:
    """The modules that parse a layout file: ``layouts`` and, where present, the module
    its ``[[equipment]]`` tables are read in."""
    found = [layouts]
    if importlib.util.find_spec("casn_marl.layout_equipment") is not None:
        found.append(importlib.import_module("casn_marl.layout_equipment"))
    return found


def _field_names() -> set[str]:
    """Every key the loader accepts: its ``_*_KEYS`` tuples."""
    names = set()
    for module in _loader_modules():
        for attr, value in vars(module).items():
            if re.fullmatch(r"_[A-Z_]+_KEYS", attr) and isinstance(value, tuple):
                names.update(value)
    return names


def test_the_page_names_every_field_kind_and_worker_type():
    text = re.sub(r"^```.*?^```", "", PAGE.read_text(), flags=re.M | re.S)  # prose only
    quoted = set(re.findall(r"`([^`\n]+)`", text))
    words = {w for q in quoted for w in re.findall(r"[\w]+", q)}
    fields = _field_names()
    assert {"vertices", "spawn", "waypoints", "bounds"} <= fields  # the tuples were found
    kinds = set(OBSTACLE_KINDS)
    for module in _loader_modules():
        kinds |= set(getattr(module, "EQUIPMENT_KINDS", ()))
    missing = sorted((fields | kinds | set(WORKER_TYPE_NAMES)) - words)
    assert not missing, f"docs/sites.md does not name {missing}"


def test_the_page_shows_every_shipped_layout():
    text = PAGE.read_text()
    for name in available_layouts():
        assert f"(assets/layout_{name}.png)" in text, name
        assert (ROOT / "docs" / "assets" / f"layout_{name}.png").is_file(), name
        assert f"| `{name}`" in text, name  # a row in the table of layouts


def _error(data) -> str:
    with pytest.raises(ValueError) as info:
        layouts.layout_from_dict(data, source="my_site.toml")
    return str(info.value)


def test_the_pages_example_errors_are_the_loaders():
    (block,) = re.findall(r"```text\n(.*?)```", PAGE.read_text(), re.S)
    shown = block.strip().splitlines()
    box = [[0.0, 0.0], [2.0, 0.0], [2.0, 1.08], [0.0, 1.08]]
    robot = {"start": {"rect": [-3.0, -3.0, -2.5, -2.5]}, "goal": {"rect": [2.5, 2.5, 3.0, 3.0]}}
    wall = [[-4.0, 0.0], [4.0, 0.0], [4.0, 0.2], [-4.0, 0.2]]
    made = [
        _error({"obstacle": [{"vertices": box[::-1]}]}),
        _error({"obstacle": [{"vertices": box}], "workers": {"normal": [
            {"spawn": {"rect": [3.0, 3.0, 4.0, 4.0]}, "goal": {"rect": [3.0, 3.0, 4.0, 4.0]}},
            {"spawn": {"rect": [3.0, 3.0, 4.0, 4.0]}, "goal": {"rect": [0.5, 0.2, 1.5, 0.8]}},
        ]}}),
        _error({"bounds": [-4.0, -4.0, 4.0, 4.0], "obstacle": [{"vertices": wall}],
                "robot": robot}),
        _error({"obstacle": [{"vertices": box}, {"vertices": box}, {"kind": "pillar",
                "vertices": box}]}),
    ]  # fmt: skip
    assert made == shown


@pytest.mark.slow
def test_the_pictures_script_draws_every_layout(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(ROOT / "docs" / "site_pictures.py"), str(tmp_path)],
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg", "PATH": ""},
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name in available_layouts():
        png = tmp_path / f"layout_{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
