"""Which source files a predictor's results depend on, and their hash: the code part of the harness's cache
keys (`plan.Task.code`).

A predictor's files are its factory's module and every module of `predictors`, `f1race_env` or the factory's
own top-level package that the module imports, directly or through each other, at any depth (read from the
source with `ast`, so imports inside functions count, and relative imports too); plus what every predictor
shares: the package's `__init__`, `registry` (its presets set a predictor's defaults), `base`, the
`conformal` subpackage (the harness calibrates regions around every predictor) and `benchmarks.metrics`.
The registry's own imports are not followed: it imports every predictor. So a change to
`predictors/pcmp_st.py` retrains `pcmp_st`, not the LSTM.

The hash reads each file's syntax tree without its docstrings (`normalized_source`): editing a comment or a
docstring keeps the cache, any change to the code does not. A plug-in that builds another predictor by name
(``predictors.make("pcmp")``) depends on code this scan cannot see; its key covers its own package.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib
import inspect
import sys
from pathlib import Path

import f1race_env
import predictors
from predictors import registry

PACKAGE = Path(predictors.__file__).resolve().parent
ROOT = PACKAGE.parent
METRICS = ROOT / "benchmarks" / "metrics.py"
#: Packages whose imports are followed, besides a plug-in's own, by name -> folder.
FOLLOWED = {"predictors": PACKAGE, "f1race_env": Path(f1race_env.__file__).resolve().parent}
#: Modules whose imports are not followed (the registry imports every predictor).
NOT_FOLLOWED = (PACKAGE / "registry.py",)


def factory_source(ref: str) -> Path:
    """The source file of the factory of `ref` (a registered name or ``module:factory``), through
    `functools.wraps` wrappers and `functools.partial`."""
    if ":" in ref:
        module_name, _, attr = ref.partition(":")
        factory = getattr(importlib.import_module(module_name), attr)
    else:
        factory = registry._lookup(ref)
    while True:
        factory = inspect.unwrap(factory)
        if not isinstance(factory, functools.partial):
            break
        factory = factory.func
    try:
        path = inspect.getsourcefile(factory)
    except TypeError:
        path = None
    if path is None:
        raise ValueError(f"the factory of predictor {ref!r} ({factory!r}) has no Python source file to hash")
    return Path(path).resolve()


def _package_root(path: Path) -> tuple[str, Path] | None:
    """(top-level package name, its folder) of a module file, or None for a module outside any package."""
    folder = path.parent
    if not (folder / "__init__.py").is_file():
        return None
    while (folder.parent / "__init__.py").is_file():
        folder = folder.parent
    return folder.name, folder


def _module_file(parts: list[str], packages: dict[str, Path]) -> Path | None:
    """The file of the module `parts` ("pkg", "sub", ...) of a followed package, None if it is not one (e.g.
    a class imported from a module)."""
    folder = packages.get(parts[0])
    if folder is None:
        return None
    base = folder.joinpath(*parts[1:])
    candidates = [base / "__init__.py"] if len(parts) == 1 else [base.with_suffix(".py"), base / "__init__.py"]
    return next((c.resolve() for c in candidates if c.is_file()), None)


def imported_files(path: Path, packages: dict[str, Path]) -> set[Path]:
    """The module files of the followed `packages` that the source `path` imports anywhere in it."""
    own = _package_root(path)
    names: set[tuple[str, ...]] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(tuple(alias.name.split(".")) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from the module's own package, `level` folders up
                if own is None:
                    continue
                folder = path.parent.parents[node.level - 2] if node.level > 1 else path.parent
                base = (own[0], *folder.relative_to(own[1]).parts)
            else:
                base = ()
            module = base + tuple(node.module.split(".") if node.module else ())
            names.add(module)
            names.update(module + (alias.name,) for alias in node.names)
    files = (_module_file(list(n), packages) for n in names if n)
    return {f for f in files if f is not None}


def predictor_files(ref: str) -> list[Path]:
    """Every source file the results of predictor `ref` depend on (module docstring), sorted."""
    start = factory_source(ref)
    packages = dict(FOLLOWED)
    own = _package_root(start)
    if own is not None:
        packages.setdefault(*own)
    shared = [PACKAGE / "__init__.py", PACKAGE / "registry.py", PACKAGE / "base.py", METRICS]
    shared += sorted((PACKAGE / "conformal").rglob("*.py"))
    todo, seen = [start, *(p.resolve() for p in shared)], set()
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        if path not in NOT_FOLLOWED:
            todo.extend(imported_files(path, packages) - seen)
    return sorted(seen)


def normalized_source(text: str) -> str:
    """The syntax tree of a module's source without docstrings, comments or positions, as text: equal for
    two versions of a file exactly when they differ at most in those."""
    tree = ast.parse(text)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (
            isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
            and body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree, include_attributes=False)


def _label(path: Path) -> str:
    """A file's name relative to the folder holding its top-level package (or its own folder)."""
    own = _package_root(path)
    return str(path.relative_to(own[1].parent if own else path.parent))


def source_hash(ref: str) -> str:
    """sha256 (16 hex digits) of `predictor_files(ref)`: each file's label, then its `normalized_source`."""
    digest = hashlib.sha256()
    for path in predictor_files(ref):
        digest.update(_label(path).encode())
        digest.update(normalized_source(path.read_text()).encode())
    return digest.hexdigest()[:16]


if __name__ == "__main__":  # python -m benchmarks.run.sources NAME...: the files and hash of each predictor
    for name in sys.argv[1:] or registry.available():
        print(name, source_hash(name), *(_label(p) for p in predictor_files(name)))
