"""``dribblelab.eval.metrics``, where tools outside the package have always found
:func:`summarize` and :func:`is_blocked` (see DESIGN.md): the metrics moved to
:mod:`dribblelab.report.metrics` with the rest of the reporting; these names stay."""

from dribblelab.report.metrics import summarize
from dribblelab.spec import is_blocked

__all__ = ["is_blocked", "summarize"]
