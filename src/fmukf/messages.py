"""Messages for people: an exception as one line, the innovation gate's lost-track warning.

The command line prints these on stderr; a fleet writes them into the ``error`` and
``warnings`` columns of its summary, so both read the same.
"""

from __future__ import annotations

from fmukf.errors import FmukfError

__all__ = ["MAX_MESSAGE", "one_line", "failure_line", "GATED_WARNING", "gated_warning"]

MAX_MESSAGE = 1500
"""Longest error line printed; a longer one (a huge offending value) is cut in the middle."""


def one_line(exc: BaseException) -> str:
    """The exception's message on one line (its type's name when it has none), at most
    :data:`MAX_MESSAGE` characters and an ellipsis."""
    text = " ".join((str(exc) or type(exc).__name__).split())
    if len(text) > MAX_MESSAGE:
        half = MAX_MESSAGE // 2
        text = f"{text[:half]} ... {text[-half:]}"
    return text


def failure_line(exc: BaseException) -> str:
    """:func:`one_line`, with ``unexpected <type>:`` before a failure that fmukf does not
    raise itself (anything but an :class:`~fmukf.errors.FmukfError` or ``OSError``)."""
    text = one_line(exc)
    if not isinstance(exc, (FmukfError, OSError)):
        text = f"unexpected {type(exc).__name__}: {text}"
    return text


GATED_WARNING = 0.05
"""Share of samples with gated measurements above which a run warns of a lost track."""


def gated_warning(gated: int, samples: int) -> str | None:
    """The warning for a run whose innovation gate skipped measurements in ``gated`` of
    its ``samples`` samples, or None while that is at most :data:`GATED_WARNING` of them."""
    if gated > GATED_WARNING * samples:
        return (f"the innovation gate skipped measurements in more than "
                f"{100 * GATED_WARNING:g} % of the samples: the filter may have lost track")
    return None
