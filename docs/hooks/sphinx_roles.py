"""Griffe extension for the API reference: the docstrings' Sphinx roles and literal-block
markers read as Markdown.

``:class:`Cache``` and ``:func:`~frameskip.prune``` become the inline code ``Cache`` and
``prune`` (``~`` keeps the last name, as Sphinx shows it); a paragraph ending in ``::`` (an
indented literal block follows) ends in ``:``.
The docstrings stay as they are in the source; only what the site renders changes.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

ROLE = re.compile(r":(?:py:)?(?:func|class|mod|meth|data|attr|exc|obj|const):`(~?)\.?([^`]+)`")
LITERAL_MARKER = re.compile(r"(?<=\S)::$", flags=re.M)


def _code(match: re.Match) -> str:
    short, name = match.groups()
    return f"`{name.rsplit('.', 1)[-1] if short else name}`"


def to_markdown(text: str) -> str:
    """``text`` with Sphinx roles as inline code and ``::`` literal-block markers as ``:``."""
    return LITERAL_MARKER.sub(":", ROLE.sub(_code, text))


class SphinxRoles(griffe.Extension):
    """Rewrites every loaded object's docstring with :func:`to_markdown`."""

    def on_object(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = to_markdown(obj.docstring.value)
