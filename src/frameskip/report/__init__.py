"""See what FrameSkip keeps: episode figures, an offline HTML report and cache comparison.

Needs the ``report`` extra (matplotlib, jinja2); figures are drawn with the Agg canvas, so no
display is needed. Modules:

* :mod:`frameskip.report.figures` — the per-episode timeline figure and the summary plots
  (matplotlib ``Figure`` objects).
* :mod:`frameskip.report.stats` — numbers behind the report (gaps, correlations, per task).
* :mod:`frameskip.report.compare` — Jaccard agreement of the retained sets of two caches.
* :mod:`frameskip.report.html` — the static report (jinja2 templates, images as files).
* :mod:`frameskip.report.cli` — the ``inspect``, ``report`` and ``compare`` commands.
"""

from __future__ import annotations

__all__ = ["build_report", "compare_caches", "episode_figure", "episode_view", "jaccard"]


def __getattr__(name: str):
    # Lazy, so that importing the package does not import matplotlib until it is needed.
    if name in ("episode_figure", "episode_view"):
        from frameskip.report import figures

        return getattr(figures, name)
    if name in ("compare_caches", "jaccard"):
        from frameskip.report import compare

        return getattr(compare, name)
    if name == "build_report":
        from frameskip.report.html import build_report

        return build_report
    raise AttributeError(f"module 'frameskip.report' has no attribute {name!r}")
