"""Numbers in the leaves' messages: ``1 object``, ``3 objects``."""

from __future__ import annotations

__all__ = ["counted"]


def counted(n: int, noun: str, plural: str | None = None) -> str:
    """``n`` and ``noun``, the plural (``noun + "s"`` unless given) for any n but 1."""
    return f"{n} {noun if n == 1 else plural or noun + 's'}"
