"""The code blocks of a Markdown page, and running them as a reader would.

A fence's word (after the three backticks) says what its block is:

* ``python``: run with ``exec``; the blocks of one page share one namespace, in page order;
* ``sh`` (or ``bash``): run by ``bash -e`` (lines ending in ``\\`` continue), with the
  ``bin`` folder of the running Python first on ``PATH``, so ``fmukf`` is this checkout's;
* ``toml``: parsed, so it must be valid TOML;
* ``output``: what the run block above it printed: each of its lines (but ``...``) must be a
  line of that block's standard output, so shown output cannot drift from the code's;
* anything else (``text``, ``console``, ``c``, ``modelica``, ...): shown, never run:
  printed output, commands that need what a test cannot have (another machine, a download,
  an FMU of the reader's own), code in another language.

A fence without a word is refused: every block says what it is. A page runs in a folder of
its own, its blocks in order, so a block may read what an earlier block of the page wrote.

``python tests/doc_blocks.py PAGE.md ...`` runs pages and rewrites the figures of their
``output`` blocks where the code now prints other numbers on lines of the same shape (the
text with its numbers masked), and names the lines it could not match: after a change that
moves figures, rerun it and read the diff.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import subprocess
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUN = {"python", "sh", "bash"}
PARSED = {"toml"}
FENCE = re.compile(r"^```([^\n`]*)\n(.*?)^```\s*$", flags=re.S | re.M)


@dataclass(frozen=True)
class Block:
    """One fenced block: its word, its text and the line of its fence."""

    kind: str
    text: str
    line: int


@dataclass
class Ran:
    """What running a page's blocks gave, block by block."""

    blocks: list[Block] = field(default_factory=list)
    stdout: list[str] = field(default_factory=list)
    stderr: list[str] = field(default_factory=list)
    namespace: dict = field(default_factory=dict)

    def output_of(self, kind: str, contains: str) -> str:
        """The stdout of the first block of ``kind`` whose text contains ``contains``."""
        return next(o for b, o in zip(self.blocks, self.stdout)
                    if b.kind == kind and contains in b.text)


def blocks(page: Path) -> list[Block]:
    """The fenced blocks of ``page``; a fence without a word is an error."""
    text = page.read_text(encoding="utf-8")
    out = []
    for m in FENCE.finditer(text):
        kind = m.group(1).strip().split()[0] if m.group(1).strip() else ""
        line = text.count("\n", 0, m.start()) + 1
        if not kind:
            raise AssertionError(f"{page}:{line}: a fence without a word; write ```text for "
                                 f"a block that is shown, not run (see {__name__})")
        out.append(Block(kind, m.group(2), line))
    return out


def pages() -> list[Path]:
    """The README and every page of the documentation site."""
    docs = sorted(p for p in (ROOT / "docs").rglob("*.md") if "hooks" not in p.parts)
    return [ROOT / "README.md", *docs]


def run_page(page: Path, folder: Path, timeout: float = 600, check_outputs: bool = True) -> Ran:
    """Run ``page``'s blocks in ``folder``, in order; fail naming the page, line and output
    of the first block that fails (``output`` blocks unchecked without ``check_outputs``)."""
    ran = Ran(namespace={"__name__": "__main__"})
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    for block in blocks(page):
        where = f"{page.relative_to(ROOT)}:{block.line}"
        out = err = ""
        if block.kind in ("sh", "bash"):
            proc = subprocess.run(["bash", "-e", "-c", block.text], cwd=folder, env=env,
                                  capture_output=True, text=True, timeout=timeout)
            out, err = proc.stdout, proc.stderr
            if proc.returncode != 0:
                raise AssertionError(f"{where}: the {block.kind} block exited with "
                                     f"{proc.returncode}\n--- stdout\n{out}\n--- stderr\n{err}")
        elif block.kind == "python":
            buffer = io.StringIO()
            with _cwd(folder), contextlib.redirect_stdout(buffer):
                try:
                    exec(compile(block.text, where, "exec"), ran.namespace)
                except Exception as exc:
                    raise AssertionError(f"{where}: the python block raised {exc!r}\n"
                                         f"--- stdout\n{buffer.getvalue()}") from exc
            out = buffer.getvalue()
        elif block.kind == "output":
            out = _printed_before(where, ran)
            if check_outputs:
                _check_output(where, block, out)
        elif block.kind in PARSED:
            try:
                tomllib.loads(block.text)
            except tomllib.TOMLDecodeError as exc:
                raise AssertionError(f"{where}: not valid TOML: {exc}") from None
        ran.blocks.append(block)
        ran.stdout.append(out)
        ran.stderr.append(err)
    return ran


def _printed_before(where: str, ran: Ran) -> str:
    """What the last run block so far printed."""
    before = next((o for b, o in zip(reversed(ran.blocks), reversed(ran.stdout))
                   if b.kind in RUN), None)
    if before is None:
        raise AssertionError(f"{where}: an output block with no run block before it")
    return before


def _check_output(where: str, block: Block, before: str) -> None:
    """Each line of an ``output`` block is a line the run block before it printed."""
    printed = {line.rstrip() for line in before.splitlines()}
    for line in block.text.splitlines():
        if line.strip() and line.strip() != "..." and line.rstrip() not in printed:
            raise AssertionError(f"{where}: the page shows {line.strip()!r}, which the block "
                                 f"above did not print; it printed:\n{before}")


@contextlib.contextmanager
def _cwd(folder: Path):
    previous = Path.cwd()
    os.chdir(folder)
    try:
        yield
    finally:
        os.chdir(previous)


NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def refresh(page: Path, folder: Path) -> list[str]:
    """Run ``page`` and rewrite its ``output`` blocks' lines that the code now prints with
    other numbers (the same line with its numbers masked); return the lines left unmatched."""
    ran = run_page(page, folder, check_outputs=False)
    text = page.read_text(encoding="utf-8")
    spans = [m.span(2) for m in FENCE.finditer(text)]
    missing, pieces, end = [], [], 0
    for (start, stop), block, printed in zip(spans, ran.blocks, ran.stdout):
        if block.kind != "output":
            continue
        lines = [line.rstrip() for line in printed.splitlines()]
        new = []
        for line in block.text.splitlines():
            if not line.strip() or line.strip() == "..." or line.rstrip() in lines:
                new.append(line)
                continue
            shape = NUMBER.sub("#", line.rstrip())
            same = [p for p in lines if NUMBER.sub("#", p) == shape]
            if len(same) == 1:
                new.append(same[0])
            else:
                new.append(line)
                missing.append(f"{page.relative_to(ROOT)}:{block.line}: {line.strip()}")
        pieces += [text[end:start], "\n".join(new) + "\n"]
        end = stop
    page.write_text("".join(pieces) + text[end:], encoding="utf-8")
    return missing


if __name__ == "__main__":
    import tempfile

    left = []
    for name in sys.argv[1:]:
        with tempfile.TemporaryDirectory() as tmp:
            left += refresh(Path(name).resolve(), Path(tmp))
    for line in left:
        print(f"not matched, edit by hand: {line}")
    sys.exit(1 if left else 0)
