"""The architecture as code: import directions of docs/architecture.md, and every config field
declared once."""

import ast
import dataclasses
import typing
from pathlib import Path

from pbrl_torchrl.recipes.config import RunConfig

SRC = Path(__file__).resolve().parents[1] / "src" / "pbrl_torchrl"


def imported_packages(path: Path) -> set[str]:
    """Second-level pbrl_torchrl packages a file imports (module level and inside functions)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""] if isinstance(node, ast.ImportFrom) else []
        for name in names:
            parts = name.split(".")
            if parts[0] == "pbrl_torchrl" and len(parts) > 1:
                out.add(parts[1])
    return out


def package_imports(package: str) -> set[str]:
    files = [SRC / f"{package}.py"] if (SRC / f"{package}.py").exists() else list((SRC / package).rglob("*.py"))
    return set().union(*(imported_packages(f) for f in files)) - {package}


def test_import_directions():
    assert package_imports("population") <= {"registry", "checkpoint", "errors"}, package_imports("population")
    assert not package_imports("envs") & {"objectives", "recipes", "deploy", "population"}, package_imports("envs")
    assert not package_imports("objectives") & {"recipes", "deploy", "envs"}, package_imports("objectives")
    assert not package_imports("modules") & {"objectives", "recipes", "deploy"}
    assert not package_imports("recipes") & {"deploy", "cli"}, package_imports("recipes")
    for package in ("population", "objectives", "modules", "envs", "recipes", "logging", "data"):
        assert "deploy" not in package_imports(package), package
    for package in ("population", "objectives", "modules", "envs", "recipes", "logging", "data", "deploy", "plotting"):
        assert "experiments" not in package_imports(package), package  # the top layer: only the CLI uses it
    light = ["registry.py", "errors.py", "atomic.py", "objectives/settings.py", "recipes/config.py", "recipes/algorithms.py"]
    for name in light:  # checked before the framework imports: no torch at module level
        tree = ast.parse((SRC / name).read_text())
        top = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
        mods = [a.name for n in top if isinstance(n, ast.Import) for a in n.names] + [n.module for n in top if isinstance(n, ast.ImportFrom)]
        assert not any(m and m.split(".")[0] in ("torch", "torchrl", "tensordict", "mujoco") for m in mods), (name, mods)


def test_every_config_field_is_declared_once():
    """No field name is declared in two config classes unless one inherits it from the other
    (a subclass redeclares a field only to change its default)."""
    classes = set()

    def collect(cls):
        for klass in cls.__mro__:
            if dataclasses.is_dataclass(klass):
                classes.add(klass)
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            for tp in (hints[f.name], *typing.get_args(hints[f.name])):
                if dataclasses.is_dataclass(tp):
                    collect(tp)

    collect(RunConfig)
    assert len(classes) >= 10, sorted(c.__name__ for c in classes)
    declared, problems = {}, []
    for cls in classes:
        for name in cls.__dict__.get("__annotations__", {}):
            declared.setdefault(name, []).append(cls)
    # the same word for two different keys of different sections, not one field declared twice
    declared.pop("name")  # name (the run) and env.name (the task)
    declared.pop("seed")  # seed (the run: weights, PBT) and env.seed (the envs; null: the run's)
    for name, owners in declared.items():
        roots = [c for c in owners if not any(c is not o and issubclass(c, o) for o in owners)]
        problems.extend([f"{name!r} is declared in unrelated classes {sorted(c.__name__ for c in roots)}"] if len(roots) != 1 else [])
        if len(roots) != 1:
            continue
        assert all(issubclass(c, roots[0]) for c in owners)  # the rest only change its default
    assert not problems, problems
