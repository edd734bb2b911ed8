"""A griffe extension: the docstrings' reStructuredText roles (``:class:`Pose```) as Markdown code spans.

The package's docstrings also serve ``help()`` and IDEs, where Sphinx roles are common; mkdocstrings
reads docstrings as Markdown, where a role would show as ``:class:`` text. Literals in double
backticks are already code spans in Markdown.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

_LITERAL = re.compile(r"(?<!`)``(?!`)")  # a double backtick, not part of a ``` fence
_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|data|attr|mod|exc|obj|const):`~?([^`]+)`")


def rst_to_markdown(text: str) -> str:
    """``:role:`x``` (and ``:role:`~a.b.x```) as `` `x` ``; double-backtick literals as single ones."""
    return _LITERAL.sub("`", _ROLE.sub(r"`\1`", text))


class RstRoles(griffe.Extension):
    """Rewrites every object's docstring once it is loaded."""

    def on_object(self, *, obj: griffe.Object, **_: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = rst_to_markdown(obj.docstring.value)
