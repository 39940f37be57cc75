"""The leaf registry: every leaf type by YAML name, and where leaf types come from.

Defining a :class:`~bt_search.language.leaf.Leaf` subclass with a ``leaf_name`` registers
it here. Before the registry is first read, the standard leaves (the package named by
:data:`STANDARD_LEAVES`, imported by name so this room does not depend on it) and every
entry point of the group :data:`ENTRY_POINT_GROUP` are imported; a tree file's
``imports:`` go through :func:`load_leaf_modules`. A leaf name defined twice is an error.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
import re
import sys
import types
from collections.abc import Sequence
from pathlib import Path

from bt_search.errors import Location, TreeError, did_you_mean
from bt_search.language.args import show_value

__all__ = [
    "ENTRY_POINT_GROUP",
    "STANDARD_LEAVES",
    "get_leaf",
    "load_leaf_modules",
    "register",
    "registry",
    "unknown_node_message",
]

ENTRY_POINT_GROUP = "bt_search.leaves"
STANDARD_LEAVES = "bt_search.leaves"

# leaf name -> Leaf subclass
_REGISTRY: dict[str, type] = {}
_PLUGINS = {"loaded": False, "loading": False}


def register(cls: type) -> None:
    """Register a leaf class under its ``leaf_name`` (TypeError if another has it)."""
    name = cls.leaf_name
    old = _REGISTRY.get(name)
    if old is not None and (old.__module__, old.__qualname__) != (
        cls.__module__,
        cls.__qualname__,
    ):
        raise TypeError(
            f"leaf name '{name}' is defined twice: by {old.__module__}.{old.__qualname__} "
            f"and by {cls.__module__}.{cls.__qualname__}"
        )
    _REGISTRY[name] = cls  # the same class again (a module reloaded) replaces itself


def _load_plugins() -> None:
    """Import the standard leaves and the ``bt_search.leaves`` entry points, once."""
    if _PLUGINS["loaded"] or _PLUGINS["loading"]:
        return
    _PLUGINS["loading"] = True
    try:
        try:
            importlib.import_module(STANDARD_LEAVES)
        except ModuleNotFoundError as exc:
            if exc.name != STANDARD_LEAVES:  # a dependency of the leaves is missing
                raise TreeError(
                    f"cannot import the standard leaves: {exc}", file=STANDARD_LEAVES
                ) from exc
        except TreeError:
            raise
        except Exception as exc:
            raise TreeError(
                f"cannot import the standard leaves: {type(exc).__name__}: {exc}",
                file=STANDARD_LEAVES,
            ) from exc
        for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
            try:
                ep.load()
            except Exception as exc:
                raise TreeError(
                    f"cannot load leaf plugin '{ep.name}' ({ep.value}) from entry point group "
                    f"'{ENTRY_POINT_GROUP}': {type(exc).__name__}: {exc}",
                    file=f"<entry point {ep.name}>",
                ) from exc
        _PLUGINS["loaded"] = True
    finally:
        _PLUGINS["loading"] = False


def registry() -> dict[str, type]:
    """Every registered leaf type by YAML name (standard leaves and plugins loaded first)."""
    _load_plugins()
    return dict(sorted(_REGISTRY.items()))


def get_leaf(name: str) -> type:
    """The leaf type registered as ``name``; TreeError (with a did-you-mean) if none."""
    leaves = registry()
    try:
        return leaves[name]
    except KeyError:
        raise TreeError(f"unknown leaf '{name}'{did_you_mean(name, leaves)}") from None


def _is_module_name(name: object) -> bool:
    return isinstance(name, str) and bool(name) and all(p.isidentifier() for p in name.split("."))


def load_leaf_modules(
    names: Sequence[str],
    where: Sequence[Location | None] | None = None,
    search_dir: str | Path | None = None,
) -> list[types.ModuleType]:
    """Import user modules that define leaves (a tree file's ``imports:``).

    A module is looked for on the Python path, then in ``search_dir`` (the tree file's
    folder). ``where[i]`` is where ``names[i]`` was written; a module that cannot be
    imported (missing, a syntax error, a bad leaf declaration) is a :class:`TreeError` there.
    """
    _load_plugins()
    modules = []
    for i, name in enumerate(names):
        loc = where[i] if where is not None and i < len(where) else None
        if not _is_module_name(name):
            raise TreeError.at(loc, f"{show_value(name)} is not a Python module name")
        added = None
        if search_dir is not None and str(search_dir) not in sys.path:
            added = str(search_dir)
            sys.path.append(added)
        try:
            modules.append(importlib.import_module(name))
        except ModuleNotFoundError as exc:
            missing = exc.name or ""
            if missing and (name == missing or name.startswith(missing + ".")):
                looked = f" (looked on the Python path and in {search_dir})" if search_dir else ""
                message = f"cannot import leaf module '{name}': no module named '{missing}'"
                raise TreeError.at(loc, message + looked) from None
            message = f"cannot import leaf module '{name}': {exc}"
            raise TreeError.at(loc, message) from exc
        except SyntaxError as exc:
            message = f"syntax error in leaf module '{name}': {exc.msg}"
            if exc.filename and exc.lineno:
                raise TreeError(message, exc.filename, exc.lineno, exc.offset) from None
            raise TreeError.at(loc, message) from None
        except TreeError:
            raise
        except Exception as exc:
            message = f"cannot import leaf module '{name}': {type(exc).__name__}: {exc}"
            raise TreeError.at(loc, message) from exc
        finally:
            if added is not None and added in sys.path:
                sys.path.remove(added)
    return modules


# ---------------------------------------------------------------------------------------
# An unknown node: a leaf of a module the tree does not import?

_MAX_SOURCE_BYTES = 1_000_000


def _module_files(folder: Path) -> list[tuple[Path, str]]:
    """The Python files directly in ``folder`` and in the packages directly inside it,
    with the module name each has when ``folder`` is on the Python path."""
    found: list[tuple[Path, str]] = []
    try:
        entries = sorted(folder.iterdir())
    except OSError:
        return found
    for entry in entries:
        if entry.name.startswith("."):
            continue
        if entry.suffix == ".py" and entry.is_file():
            found.append((entry, entry.stem))
        elif entry.is_dir() and (entry / "__init__.py").is_file():
            for sub in sorted(entry.glob("*.py")):
                name = entry.name if sub.stem == "__init__" else f"{entry.name}.{sub.stem}"
                found.append((sub, name))
    return found


def find_leaf_source(name: str, search_dir: str | Path | None) -> tuple[Path, str, bool] | None:
    """A Python file that defines leaf ``name`` (its text sets ``leaf_name`` to it) but has
    not been imported: looked for beside the tree file (``search_dir``), in the folder
    above it and in the working directory, each with the packages directly inside it.

    Returns the file, its module name and whether ``imports:`` finds it as it is (the
    file lies beside the tree, or its folder is on the Python path); None if none does.
    The files are read as text, never imported.
    """
    pattern = re.compile(r"""leaf_name\s*=\s*["']""" + re.escape(name) + r"""["']""")
    folders: list[Path] = []
    if search_dir is not None:
        folders += [Path(search_dir), Path(search_dir).parent]
    folders.append(Path.cwd())
    seen: set[Path] = set()
    on_path = {Path(p or ".").resolve() for p in sys.path}
    for i, folder in enumerate(folders):
        resolved = folder.resolve()
        if resolved in seen:
            continue
        seen.add(resolved)
        for file, module in _module_files(folder):
            try:
                if file.stat().st_size > _MAX_SOURCE_BYTES:
                    continue
                text = file.read_text(errors="replace")
            except OSError:
                continue
            if pattern.search(text):
                beside = search_dir is not None and i == 0
                return file, module, beside or resolved in on_path
    return None


def unknown_node_message(
    name: str,
    choices: Sequence[str],
    search_dir: str | Path | None,
    imports: str = "'imports:'",
) -> str:
    """The message for an unknown node type ``name``: where a file beside the tree (or
    near it) defines it as a leaf, the module to import; else the closest of
    ``choices`` and a reminder that a leaf of one's own needs its module imported.
    ``imports`` names where a tree lists its modules (``'imports:'`` in YAML)."""
    subject = f"unknown node type '{name}'"
    found = find_leaf_source(name, search_dir)
    if found is not None:
        file, module, importable = found
        shown = os.path.relpath(file)
        if shown.startswith(".."):
            shown = str(file.resolve())
        if importable:
            return (
                f"{subject}: it is a leaf of module '{module}' ({shown}), which this tree "
                f"does not import: add '{module}' to {imports}"
            )
        return (
            f"{subject}: it is a leaf defined in {shown}, which this tree does not import: "
            f"list its module in {imports} (a module beside the tree file or on the "
            "Python path)"
        )
    return (
        f"{subject}{did_you_mean(name, choices)}; a leaf of your own needs its module in {imports}"
    )
