"""Griffe extension for the API reference: Sphinx roles in docstrings as code.

fmukf's docstrings cite objects the reStructuredText way (``:class:`~fmukf.spec.FilterSpec```);
Markdown has no roles, so each becomes inline code: the last component with ``~``, the
whole name without."""

from __future__ import annotations

import re

import griffe

ROLE = re.compile(r":(?:py:)?[a-z]+:`(~?)([^`]+)`")


def _code(match: re.Match) -> str:
    short, name = match.group(1), match.group(2)
    return f"`{name.rsplit('.', 1)[-1] if short else name}`"


class SphinxRolesAsCode(griffe.Extension):
    """Rewrite every role in an object's docstring as inline code."""

    def on_instance(self, *, obj, **kwargs) -> None:   # noqa: ARG002 - griffe's signature
        if obj.docstring is not None:
            obj.docstring.value = ROLE.sub(_code, obj.docstring.value)
