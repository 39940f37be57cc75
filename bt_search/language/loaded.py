"""What loading a tree file gives: :class:`LoadedTree` (YAML and XML loaders alike)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import py_trees

__all__ = ["LoadedTree"]


@dataclass
class LoadedTree:
    """A loaded tree: its name, description, effective params and the built root."""

    name: str
    description: str
    params: dict[str, object]
    root: py_trees.behaviour.Behaviour
    path: Path
    imports: list[str] = field(default_factory=list)
