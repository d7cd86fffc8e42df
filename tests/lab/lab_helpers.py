"""Helpers of the laboratory tests."""

from __future__ import annotations


def sets(pairs) -> list[str]:
    """``--set`` arguments of ``KEY=VALUE`` strings."""
    return [a for kv in pairs for a in ("--set", kv)]
