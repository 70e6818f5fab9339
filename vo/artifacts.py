"""The artifact layer: atomic writes and content-addressed stage caches.

Every stage whose result is kept on disk (a generated drive, a reconstruction, a robot
recording, a sweep job) is named by :func:`stage_key`: a digest of its inputs, its options and
:func:`code_digest` of the modules that compute it, so changing any of them (an option, an
input file, the source of any project module the stage imports, directly or not) misses the
cache instead of reading a stale result. Writes go through the atomic helpers re-exported
from :mod:`anfis_torch.atomic` (the project's one implementation).

Example:
    >>> key = stage_key("reconstruction", {"sequence": "abc"}, {"fast": True},
    ...                 code=code_digest("vo.reconstruct.ground"))
    >>> len(key)
    32
"""

from __future__ import annotations

import ast
import contextlib
import functools
import hashlib
import importlib.util
import json
import os
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import filelock

from anfis_torch.atomic import (
    atomic_folder,
    atomic_path,
    remove_stale_temporaries,
    write_bytes_atomic,
    write_text_atomic,
)

__all__ = [
    "PROJECT_PACKAGES",
    "atomic_folder",
    "atomic_path",
    "code_digest",
    "module_closure",
    "remove_stale_temporaries",
    "stage_key",
    "stage_lock",
    "write_bytes_atomic",
    "write_text_atomic",
]

#: Top-level packages whose source is part of a stage's code digest.
PROJECT_PACKAGES = ("vo", "anfis_torch")


def _module_file(name: str) -> Path | None:
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None
    if spec is None or spec.origin is None or not spec.origin.endswith(".py"):
        return None
    return Path(spec.origin)


@functools.lru_cache(maxsize=1024)
def _syntax_tree(source: bytes, filename: str) -> ast.Module:
    """The parsed module, once per source text (closures of several stages share files)."""
    return ast.parse(source, filename=filename)


def _imported_names(
    path: Path, module: str, *, top_level_only: bool, packages: tuple[str, ...]
) -> set[str]:
    """Project modules named by the imports of ``path`` (relative ones resolved).

    Imports inside functions count unless ``top_level_only`` (a parent package's
    ``__init__`` runs only its top level when a submodule is imported), and so do
    ``importlib.import_module("vo.x")`` calls with a literal name.
    """
    source = path.read_bytes()
    tree = _syntax_tree(source, str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    if top_level_only:
        nodes: Iterable[ast.AST] = tree.body
    else:  # import statements are statements: expressions matter only for import_module
        nodes = _walk_runtime(tree, statements_only=b"import_module" not in source)
    names: set[str] = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                anchor = ".".join(parts[: len(parts) - node.level + 1])
                base = f"{anchor}.{base}" if base else anchor
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names)  # submodules
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            func = node.func
            called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if called == "import_module":
                names.add(str(node.args[0].value))
    return {n for n in names if n.split(".")[0] in packages}


def _is_type_checking(node: ast.AST) -> bool:
    test = node.test if isinstance(node, ast.If) else None
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


_STATEMENT_NODES = (ast.stmt, ast.excepthandler, ast.match_case)


def _walk_runtime(tree: ast.AST, *, statements_only: bool = False) -> Iterator[ast.AST]:
    """Every node of ``tree`` but the bodies of ``if TYPE_CHECKING:`` (never run).

    ``statements_only`` leaves out expressions (about nine nodes in ten of a module): enough
    for the import statements, not for calls.
    """
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        if _is_type_checking(node):
            todo.extend(node.orelse)  # type: ignore[attr-defined]
            continue
        children = ast.iter_child_nodes(node)
        if statements_only:
            todo.extend(child for child in children if isinstance(child, _STATEMENT_NODES))
        else:
            todo.extend(children)


@functools.lru_cache(maxsize=64)
def module_closure(
    *modules: str, packages: tuple[str, ...] = PROJECT_PACKAGES
) -> tuple[tuple[str, Path], ...]:
    """The project modules that ``modules`` import, directly or not, with their files.

    Found statically (the source is parsed; nothing is imported beyond locating packages).
    Every module's parent packages are included with what their ``__init__`` imports at its
    top level, as Python runs that much of them too.

    Args:
        *modules: the stage's modules.
        packages: the top-level packages whose modules count (others are third-party code).

    Returns:
        ``(module name, file)`` pairs sorted by name.
    """
    found: dict[str, Path] = {}
    followed: set[str] = set()
    todo = [(name, False) for name in modules]
    while todo:
        name, top_level_only = todo.pop()
        if name in followed or (top_level_only and name in found):
            continue
        path = _module_file(name)
        if path is None:
            continue
        found[name] = path
        if not top_level_only:
            followed.add(name)
        parts = name.split(".")
        todo.extend((".".join(parts[:k]), True) for k in range(1, len(parts)))
        imported = _imported_names(path, name, top_level_only=top_level_only, packages=packages)
        todo.extend((n, False) for n in imported if n not in followed)
    return tuple(sorted(found.items()))


def code_digest(*modules: str, packages: tuple[str, ...] = PROJECT_PACKAGES) -> str:
    """A 16-hex-digit digest of the source of ``modules`` and every project module they import.

    ``packages`` are the top-level packages that count as the project's (an application adds
    its own, e.g. ``("vo", "anfis_torch", "experiments")``). Cached per process
    (:func:`module_closure`); an edit made while the process runs is seen by the next process.
    """
    digest = hashlib.sha256()
    for name, path in module_closure(*modules, packages=packages):
        digest.update(name.encode())
        digest.update(b"\0")
        digest.update(path.read_bytes())
        digest.update(b"\0")
    return digest.hexdigest()[:16]


def stage_key(stage: str, inputs: Any, options: Mapping[str, Any] | Any, *, code: str) -> str:
    """The 32-hex-digit name of a stage's result: its kind, inputs, options and code digest.

    Args:
        stage: what the stage is ("reconstruction", "drive", ...).
        inputs: a JSON-serialisable fingerprint of its inputs (e.g. a sequence's fingerprint).
        options: its settings (a mapping, or anything whose ``repr`` is stable).
        code: :func:`code_digest` of the modules that compute it.
    """
    payload = {"stage": stage, "inputs": inputs, "options": options, "code": code}
    text = json.dumps(payload, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def stage_lock(
    path: str | Path, *, timeout_s: float = -1.0
) -> filelock.FileLock | contextlib.nullcontext[None]:
    """An exclusive lock (across processes) on the stage result at ``path``.

    Hold it from the check "is the result there?" to the write of the result, so that two
    processes needing the same result (two runs of one drive, started together) compute it
    once: the second waits, then finds it. The lock file is ``.<name>.lock`` beside ``path``;
    the kernel releases the lock of a killed process. In a folder this process cannot write
    (a read-only shared cache) nobody writes the result either, and the lock is a no-op.

    Args:
        path: the result (file or folder) the lock guards.
        timeout_s: seconds to wait for the lock before ``filelock.Timeout``; negative waits
            as long as it takes.

    Example:
        >>> import tempfile
        >>> with stage_lock(Path(tempfile.mkdtemp()) / "drive"):
        ...     pass
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    if not os.access(target.parent, os.W_OK):
        return contextlib.nullcontext()
    return filelock.FileLock(target.parent / f".{target.name}.lock", timeout=timeout_s)
