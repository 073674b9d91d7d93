"""Plain helpers shared by test modules (not fixtures)."""

from __future__ import annotations


def lookup(doc: dict, dotted: str):
    """The value at `dotted` ("evaluate.n_tasks") in a nested mapping; KeyError naming the whole key."""
    node = doc
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            raise KeyError(dotted)
        node = node[part]
    return node
