"""The "did you mean" part of an error message, defined once for every place that names the
valid choices of a bad input (manipulations, floorplans, object types, affordances, words)."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


def did_you_mean(value: object, choices: Iterable[str], n: int = 3, cutoff: float = 0.6) -> str:
    """``" Did you mean 'a', 'b'?"`` for the choices closest to ``value``, else ``""``.

    :param value: the bad input (its ``str`` is compared).
    :param choices: the valid values.
    :param n: at most this many suggestions.
    :param cutoff: similarity in [0, 1] below which a choice is not suggested.
    """
    close = difflib.get_close_matches(str(value), list(choices), n=n, cutoff=cutoff)
    return f" Did you mean {', '.join(repr(c) for c in close)}?" if close else ""
