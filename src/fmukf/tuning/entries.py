"""What a tuning searches over: the diagonal ``Q`` / ``R`` entries a caller names, and how
messages spell the caller's own argument (``--tune`` on the command line, ``tune=`` in
Python)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from fmukf.errors import SpecError
from fmukf.spec import FilterSpec
from fmukf.toml_document import format_key

__all__ = ["TuneEntry", "Spelling", "parse_tune", "checked_entries", "is_parameter", "value"]


@dataclass(frozen=True)
class TuneEntry:
    """One tuned diagonal entry: ``kind`` ``"Q"`` (a state, or an estimated parameter's
    random walk) or ``"R"`` (an output)."""

    kind: str
    name: str

    def __str__(self) -> str:
        return f"{self.kind}:{self.name}"


@dataclass(frozen=True)
class Spelling:
    """How messages name the entries' argument: ``"--tune"`` (the command line) or
    ``"tune"`` (the Python argument of :func:`fmukf.tune`)."""

    option: str = "tune"
    budget: str = ""
    """the name of the run budget's option (default: ``--max-runs`` on the command line,
    ``max_evaluations`` in Python)"""

    @property
    def budget_option(self) -> str:
        return self.budget or ("--max-runs" if self.cli else "max_evaluations")

    @property
    def cli(self) -> bool:
        return self.option.startswith("-")

    def item(self, text: str) -> str:
        """``--tune R:x`` or ``tune='R:x'``: what the caller wrote."""
        return f"{self.option} {text}" if self.cli else f"{self.option}={text!r}"

    @property
    def container(self) -> str:
        """``--tune`` or ``the tune argument``: where an entry is named."""
        return self.option if self.cli else f"the {self.option} argument"


def entry_items(text: str | Sequence[str] | None) -> list[str]:
    items: list[str] = []
    for part in ([text] if isinstance(text, str) else list(text or ["Q,R"])):
        items += [p.strip() for p in part.split(",") if p.strip()]
    return items


def parse_tune(text: str | Sequence[str] | None, spec: FilterSpec,
               spelling: Spelling | str = "tune") -> tuple[TuneEntry, ...]:
    """Entries from ``"Q,R"``, ``"R"``, ``"R:s,Q:prismatic.v"`` (or a list of such items).

    ``Q`` alone means every state with a positive ``Q`` (a state at ``Q = 0`` is kept
    there: a log-space search cannot start at 0; name it with a positive start to tune
    it), ``R`` every measured output (a ``column`` in the spec; an output without one
    is never measured and its ``R`` has no effect); default ``Q,R``.
    ``Q:<parameter>`` names an estimated parameter's random-walk variance. Unknown or
    unmeasured names raise :class:`ValueError` naming ``spelling`` (the caller's
    argument) and the valid names.
    """
    spelling = spelling if isinstance(spelling, Spelling) else Spelling(spelling)
    items = entry_items(text)
    if not items:
        raise ValueError(f"{spelling.item(text if isinstance(text, str) else '')}: name at "
                         f"least one entry, e.g. Q,R or R:s,Q:prismatic.v")
    measured = tuple(o.name for o in spec.outputs if o.column is not None)
    entries: list[TuneEntry] = []
    for item in items:
        kind, _, name = item.partition(":")
        kind, name = kind.strip(), name.strip()
        if kind not in ("Q", "R"):
            raise ValueError(f"{spelling.item(item)}: entries are Q, R, Q:<state>, "
                             f"Q:<estimated parameter> or R:<output>")
        names = spec.state_names if kind == "Q" else spec.output_names
        what = "state" if kind == "Q" else "output"
        if not name:
            chosen = ([n for n in names if spec.state(n).Q > 0] if kind == "Q"
                      else list(measured))
            if not chosen and text is None:   # the default Q,R: take what can be tuned
                continue
            if not chosen:
                raise ValueError(f"{spelling.item(item)}: no {what} to tune: "
                                 + ("every state has Q = 0; give the ones to tune a "
                                    "positive start value" if kind == "Q" else
                                    "no output is measured (each has column = \"\")"))
        elif name in names or (kind == "Q" and name in spec.estimated_names):
            if kind == "R" and name not in measured:
                raise ValueError(f"{spelling.item(item)}: output {name!r} is not measured "
                                 f"(column = \"\" in [outputs.{format_key((name,))}]), so "
                                 f"its R has no effect on the filter; measured outputs: "
                                 f"{', '.join(measured) or 'none'}")
            chosen = [name]
        else:
            estimated = (f"; estimated parameters: {', '.join(spec.estimated_names)}"
                         if kind == "Q" and spec.estimated else "")
            valid = names if kind == "Q" else measured
            raise ValueError(f"{spelling.item(item)}: {name!r} is not a "
                             f"{'measured ' if kind == 'R' else ''}{what} of the spec; valid "
                             f"{what}s: {', '.join(valid)}{estimated}")
        for n in chosen:
            if TuneEntry(kind, n) not in entries:
                entries.append(TuneEntry(kind, n))
    for kind in ("Q", "R"):   # [matrices.Q] covers the states, not the parameters
        if any(e.kind == kind and not is_parameter(spec, e) for e in entries) \
                and kind in spec.matrices:
            raise ValueError(f"{spelling.option}: the spec gives a full {kind} "
                             f"([matrices.{kind}]); tuning works on diagonal entries only: "
                             f"remove [matrices.{kind}] or leave {kind} out of "
                             f"{spelling.container}")
    if not entries:
        raise ValueError(f"{spelling.option}: nothing to tune: every state has Q = 0 and no "
                         f"output is measured")
    return tuple(entries)


def is_parameter(spec: FilterSpec, e: TuneEntry) -> bool:
    """Whether ``e`` is an estimated parameter's random-walk variance."""
    return e.kind == "Q" and e.name in spec.estimated_names


def value(spec: FilterSpec, e: TuneEntry) -> float:
    """``e``'s value in ``spec`` (physical units)."""
    if is_parameter(spec, e):
        return spec.estimated_parameter(e.name).Q
    return spec.state(e.name).Q if e.kind == "Q" else spec.output(e.name).R


def checked_entries(spec: FilterSpec, tune: str | Sequence[str] | None,
                    spelling: Spelling | str = "tune") -> tuple[TuneEntry, ...]:
    """The entries of ``tune`` (see :func:`parse_tune`), each starting positive; an
    unknown name raises :class:`~fmukf.errors.SpecError`."""
    try:
        entries = parse_tune(tune, spec, spelling)
    except ValueError as exc:
        raise SpecError(str(exc)) from None
    for e in entries:
        if is_parameter(spec, e) and not value(spec, e) > 0:
            p = spec.estimated_parameter(e.name)
            raise SpecError(f"{spec.source or 'spec'}: [parameters.{format_key((e.name,))}] "
                            f"Q = {p.Q!r}: tuning {e} searches in log space and starts from a "
                            f"positive random-walk variance; give a rough guess there, e.g. "
                            f"Q = {float(f'{p.P0 * 1e-4:.4g}'):g} (its P0 / 1e4: the prior sd "
                            f"walked in 1e4 filter periods)")
        if not value(spec, e) > 0:
            raise SpecError(f"{spec.source or 'spec'}: {e.kind} of {e.name!r} is "
                            f"{value(spec, e)!r}; tuning starts from a positive value (it "
                            f"searches in log space): give a rough guess, e.g. 1e-6")
    return entries
