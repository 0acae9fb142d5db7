"""MkDocs hook: the CLI reference (docs/cli.md) rendered from the argument parser.

Every ``<!-- fmukf-cli-reference -->`` marker in a page becomes the ``--help`` of
``fmukf`` and of each of its commands, as :func:`fmukf.cli.parser.build_parser` builds
them (80 columns), so the reference cannot drift from the code."""

from __future__ import annotations

import argparse
import os

MARKER = "<!-- fmukf-cli-reference -->"
WIDTH = "80"


def render() -> str:
    """The help of ``fmukf`` and of every command, as Markdown."""
    previous = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = WIDTH   # argparse wraps to the terminal's width
    try:
        from fmukf.cli.parser import build_parser

        parser = build_parser()
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parts = ["## fmukf", "", "```text", parser.format_help().rstrip(), "```", ""]
        for name, command in sub.choices.items():
            parts += [f"## fmukf {name}", "", "```text", command.format_help().rstrip(),
                      "```", ""]
        return "\n".join(parts)
    finally:
        if previous is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = previous


def on_page_markdown(markdown: str, page, config, files) -> str:   # noqa: ARG001 - MkDocs hook
    """Replace the marker by the rendered reference."""
    return markdown.replace(MARKER, render()) if MARKER in markdown else markdown
