"""Code fingerprints: what a cached result depends on besides its inputs.

A harness cell key and a DRL checkpoint's cache key both carry `code_fingerprint(cls, options)`,
a hash of

- the solver's *static import closure*: the source of the module defining the class and of its
  base classes' modules (and of the solvers it runs by name, `Solver.uses_solvers`: a warm
  start, LNS's start heuristics), and, transitively, of every module they import inside
  `aoibench` or inside the solver's own top-level package (a plugin), read with `ast` —
  function-level imports included, since the key is computed before `solve()` runs and the DRL
  solvers import their learners inside it. Importing `a.b.c` runs `a/__init__.py` and
  `a/b/__init__.py`, so those count too;
- aoibench's version;
- the versions of the third-party distributions the closure imports (torch, ortools, pyomo,
  numpy, ...), plus those a solver names in `Solver.libraries` because it uses them only
  indirectly (HiGHS through Pyomo), read with `importlib.metadata` without importing them;
- the bytes of the solver's input files (`Solver.input_files(options)`: a shipped or user-given
  checkpoint is an input, not code, but a changed one must rerun its cells).

Nothing but the solver classes themselves is imported to compute it (no torch, no ortools), so
an edited module changes the key of exactly the solvers whose closure holds it, and an upgrade
of aoibench or of a library reruns what it affects.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib.util
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from aoibench import __version__

#: Top-level packages whose modules are followed (the solver's own package is added).
FOLLOWED = ("aoibench",)


@dataclass(frozen=True)
class Closure:
    """The modules of a static import closure (name -> source file) and the third-party
    top-level names it imports."""

    modules: dict[str, Path]
    external: frozenset[str]


@functools.lru_cache(maxsize=64)
def _package_root(top: str) -> Path | None:
    """The folder (or file) of a top-level package, found without importing it when it is not
    yet imported."""
    mod = sys.modules.get(top)
    paths = list(getattr(mod, "__path__", []) or []) if mod is not None else []
    if paths:
        return Path(paths[0])
    if mod is not None and getattr(mod, "__file__", None):
        return Path(mod.__file__)
    try:
        spec = importlib.util.find_spec(top)
    except (ImportError, ValueError):
        return None
    if spec is None:
        return None
    if spec.submodule_search_locations:
        return Path(list(spec.submodule_search_locations)[0])
    return Path(spec.origin) if spec.origin else None


def module_file(name: str) -> Path | None:
    """The source file of module `name` (`pkg/mod.py` or `pkg/mod/__init__.py`), or None."""
    top, *rest = name.split(".")
    root = _package_root(top)
    if root is None:
        return None
    if root.is_file():
        return root if not rest else None
    base = root.joinpath(*rest)
    for cand in (base.with_suffix(".py") if rest else None, base / "__init__.py"):
        if cand is not None and cand.is_file():
            return cand
    return None


def _statements(body: list[ast.AST]) -> Iterator[ast.AST]:
    """Every statement of a body, nested ones included (in functions, classes, if / try / with
    / match blocks). An import is a statement, so expressions need not be walked."""
    for node in body:
        yield node
        for attr in ("body", "orelse", "finalbody", "handlers", "cases"):
            sub = getattr(node, attr, None)
            if isinstance(sub, list):
                yield from _statements(sub)


def _imports(path: Path, name: str) -> set[str]:
    """Every module name `path` (module `name`) imports anywhere in its body, relative imports
    resolved; `from x import y` gives both `x` and `x.y` (y may be a submodule)."""
    try:
        source = path.read_bytes()
    except OSError:
        return set()
    return set(_imports_of(source, str(path), name))


@functools.lru_cache(maxsize=512)
def _imports_of(source: bytes, filename: str, name: str) -> frozenset[str]:
    try:
        tree = ast.parse(source, filename=filename)
    except (SyntaxError, ValueError):
        return frozenset()
    is_pkg = Path(filename).name == "__init__.py"
    package = name if is_pkg else name.rpartition(".")[0]
    out: set[str] = set()
    for node in _statements(tree.body):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".") if package else []
                keep = len(parts) - (node.level - 1)
                if keep <= 0:
                    continue
                base = ".".join(parts[:keep] + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            if not base:
                continue
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names if a.name != "*")
    return frozenset(out)


def import_closure(roots: list[str], follow: tuple[str, ...] = FOLLOWED) -> Closure:
    """The modules reachable from `roots` by static imports inside the `follow` packages."""
    modules: dict[str, Path] = {}
    external: set[str] = set()
    todo = list(roots)
    while todo:
        name = todo.pop()
        top = name.split(".")[0]
        if top not in follow:
            if top and top not in sys.stdlib_module_names and top != "__future__":
                external.add(top)
            continue
        parts = name.split(".")
        # importing a.b.c runs the __init__ of a and a.b first
        for i in range(1, len(parts)):
            parent = ".".join(parts[:i])
            if parent not in modules:
                todo.append(parent)
        if name in modules:
            continue
        path = module_file(name)
        if path is None:
            continue  # `from pkg import attr`: attr is not a module
        modules[name] = path
        todo.extend(_imports(path, name) - set(modules))
    return Closure(modules, frozenset(external))


#: Import names whose distribution is named otherwise (looked up first, before the slow scan of
#: every installed distribution's file list).
ALIASES = {"yaml": "PyYAML", "sklearn": "scikit-learn", "PIL": "Pillow", "cv2": "opencv-python"}


@functools.lru_cache(maxsize=1)
def _distributions() -> dict[str, tuple[str, ...]]:
    return {k: tuple(v) for k, v in metadata.packages_distributions().items()}


@functools.lru_cache(maxsize=256)
def _dists_of(top: str) -> tuple[str, ...]:
    """The distributions providing import name `top`: the same name or a known alias first
    (cheap), else the scan of every installed distribution (about half a second, once)."""
    for name in (top, ALIASES.get(top)):
        if name is None:
            continue
        try:
            metadata.version(name)
            return (name,)
        except metadata.PackageNotFoundError:
            continue
    return _distributions().get(top, ())


def library_versions(import_names: set[str] | frozenset[str], extra: tuple[str, ...] = ()
                     ) -> dict[str, str]:
    """Distribution name -> version for top-level import names (and distribution names in
    `extra`), from package metadata: nothing is imported. Unknown names are left out."""
    dists: set[str] = set(extra)
    for top in import_names:
        dists.update(_dists_of(top))
    out = {}
    for d in sorted(dists):
        try:
            out[d] = metadata.version(d)
        except metadata.PackageNotFoundError:
            continue
    return out


def file_digest(path: Path) -> str:
    """sha256 of a file's bytes; "missing" when it cannot be read (the cell will say why)."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return "missing"


def _solvers_used(cls: type, options: dict[str, Any]) -> list[type]:
    """`cls` and, transitively, the solver classes it runs by name (`Solver.uses_solvers`);
    an id the registry cannot load is left out (the cell will fail and say why)."""
    from aoibench.solvers.registry import get_solver

    out, todo = [cls], [(cls, options)]
    while todo:
        klass, opts = todo.pop()
        uses = getattr(klass, "uses_solvers", None)
        for sid in (uses(opts) if callable(uses) else []):
            try:
                other = get_solver(sid)
            except Exception:  # noqa: BLE001 - reported by the cell that runs it
                continue
            if other not in out:
                out.append(other)
                todo.append((other, {}))
    return out


def fingerprint_parts(cls: type, options: dict[str, Any] | None = None) -> dict[str, Any]:
    """What `code_fingerprint` hashes, readable (for debugging a key that changed)."""
    options = dict(options or {})
    classes = _solvers_used(cls, options)
    roots = [k.__module__ for c in classes for k in c.__mro__ if k.__module__ != "builtins"]
    follow = tuple(dict.fromkeys((*FOLLOWED, *(c.__module__.split(".")[0] for c in classes))))
    closure = import_closure(roots, follow)
    files = getattr(cls, "input_files", None)
    inputs = [Path(p) for p in files(options)] if callable(files) else []
    extra = tuple(lib for c in classes for lib in (getattr(c, "libraries", ()) or ()))
    return {
        "aoibench": __version__,
        "modules": {n: file_digest(p) for n, p in sorted(closure.modules.items())},
        "libraries": library_versions(closure.external, extra),
        "inputs": {str(p): file_digest(p) for p in inputs},
    }


def code_fingerprint(cls: type, options: dict[str, Any] | None = None) -> str:
    """A short hash of `fingerprint_parts(cls, options)` (module docstring)."""
    import json

    blob = json.dumps(fingerprint_parts(cls, options), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]
