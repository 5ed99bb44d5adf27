"""Which source files a predictor's results depend on, for the harness's cache keys (`plan.source_hash`).

A predictor's files are its factory's module and every `predictors` module that module imports, directly or
through each other, at any depth (read from the source with `ast`, so imports inside functions count too);
plus what every predictor shares: the package's `__init__`, `registry` (its presets set a predictor's
defaults), `base`, the `conformal` subpackage (the harness calibrates regions around every predictor) and
`benchmarks.metrics`. The registry's own imports are not followed: it imports every predictor. So a change to
`predictors/pcmp_st.py` retrains `pcmp_st`, not the LSTM. The simulator's code is in the dataset's key.
"""

from __future__ import annotations

import ast
import hashlib
import importlib
import inspect
import sys
from pathlib import Path

import predictors
from predictors import registry

PACKAGE = Path(predictors.__file__).parent
METRICS = Path(__file__).resolve().parent.parent / "metrics.py"
#: Modules whose imports are not followed (the registry imports every predictor).
NOT_FOLLOWED = ("registry.py",)


def factory_module_file(ref: str) -> Path:
    """The source file of the module defining the factory of `ref` (a registered name or ``module:factory``)."""
    if ":" in ref:
        module = importlib.import_module(ref.partition(":")[0])
    else:
        factory = inspect.unwrap(registry._lookup(ref))
        module = sys.modules[factory.__module__]
    path = getattr(module, "__file__", None)
    if path is None:
        raise ValueError(f"the factory of predictor {ref!r} has no source file to hash (module {module.__name__})")
    return Path(path).resolve()


def module_file(name: str) -> Path | None:
    """The file of the `predictors` module `name` ("predictors" or "predictors.x.y"), None if it is not one
    (e.g. a class imported from a module)."""
    parts = name.split(".")[1:]
    if not parts:
        return PACKAGE / "__init__.py"
    base = PACKAGE.joinpath(*parts)
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate.resolve()
    return None


def imported_files(path: Path) -> set[Path]:
    """The `predictors` module files that the source `path` imports anywhere in it."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    wanted = (n for n in names if n == "predictors" or n.startswith("predictors."))
    return {f for f in map(module_file, wanted) if f is not None}


def predictor_files(ref: str) -> list[Path]:
    """Every source file the results of predictor `ref` depend on (module docstring), sorted."""
    shared = [PACKAGE / "__init__.py", PACKAGE / "registry.py", PACKAGE / "base.py"]
    shared += sorted((PACKAGE / "conformal").rglob("*.py"))
    todo = [factory_module_file(ref), *(p.resolve() for p in shared)]
    seen: set[Path] = set()
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        if path.name not in NOT_FOLLOWED or path.parent != PACKAGE:
            todo.extend(imported_files(path) - seen)
    return sorted(seen | {METRICS.resolve()})


def source_hash(ref: str) -> str:
    """sha256 (16 hex digits) of `predictor_files(ref)`: each file's name relative to its package's parent
    folder, then its bytes."""
    digest = hashlib.sha256()
    for path in predictor_files(ref):
        root = PACKAGE.parent if path.is_relative_to(PACKAGE) else path.parent.parent
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]
