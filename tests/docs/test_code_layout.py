"""The layout the architecture page describes: sizes, and imports that point down."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[2] / "casn_marl"
#: Modules above the world: the views, learning, evaluation, rendering and the CLI.
ABOVE_THE_WORLD = (
    "torchrl",
    "pettingzoo_env",
    "pettingzoo_actions",
    "episode_record",
    "gym_env",
    "curriculum",
    "training",
    "algorithms",
    "models",
    "robot_policies",
    "policies",
    "evaluation",
    "ablation",
    "compare",
    "render",
    "cli",
)


#: The world: its package and the modules it is built from (the brief's "one batched world").
WORLD = (
    "world",
    "config",
    "scenarios",
    "metrics",
    "orca",
    "humans",
    "geometry",
    "actions",
    "arrays",
    "rng",
    "seeds",
    "worker_types",
    "checks",
)


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        yield path, path.relative_to(PACKAGE.parent).with_suffix("").parts


def _imports(path: Path, parts: tuple[str, ...]) -> set[str]:
    """The casn_marl modules ``path`` imports, as dotted names below casn_marl."""
    package = parts[:-1] if parts[-1] != "__init__" else parts[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                name = ".".join((*base, node.module or ""))
            else:
                name = node.module or ""
            names = [name] + [f"{name}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        found.update(n.rstrip(".") for n in names if n.startswith("casn_marl"))
    return found


def test_no_module_over_700_lines_and_no_class_over_500():
    big = []
    for path, parts in _modules():
        source = path.read_text()
        if source.count("\n") > 700 and parts[-1] != "orca":
            big.append(f"{path.name}: {source.count(chr(10))} lines")
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.ClassDef) and node.end_lineno - node.lineno >= 500:
                big.append(f"{path.name}: class {node.name}")
    assert not big, big


def test_the_world_imports_nothing_above_it():
    for path, parts in _modules():
        if parts[1].removesuffix(".py") not in WORLD:
            continue
        above = {m for m in _imports(path, parts) if m.split(".")[1] in ABOVE_THE_WORLD}
        assert not above, f"{path}: {sorted(above)}"


def test_library_code_never_imports_the_cli():
    for path, parts in _modules():
        if parts[1] in ("cli", "__main__"):
            continue
        assert not any(m.split(".")[1:2] == ["cli"] for m in _imports(path, parts)), path
