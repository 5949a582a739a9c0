"""The static HTML report of a cache: a summary page and one page per sampled episode.

Layout of the output directory (opens offline: no script, font or style sheet is fetched)::

    index.html               dataset summary, plots, per-task retention, failures, episode list
    episode-<id>.html        one page per sampled episode with its timeline figure
    img/*.png                the figures, referenced by relative paths
    summary.json             the numbers of the summary page

Pages are rendered from the jinja2 templates in ``templates/`` (autoescaped).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from frameskip.idle import idle_summary, idle_table
from frameskip.report import figures, stats
from frameskip.report.dataset import open_dataset

logger = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]
"""``progress(stage, done, total)``: stages ``summary`` (plots) and ``episodes`` (pages)."""


@dataclass(frozen=True)
class ReportResult:
    index: Path
    episode_pages: dict[int, Path]
    sampled: np.ndarray
    seconds: float
    dataset_mismatches: list[str] = field(default_factory=list)
    """What differs between the dataset now and the one the cache was built from."""


def _environment():
    from jinja2 import Environment, PackageLoader, StrictUndefined, select_autoescape

    env = Environment(
        loader=PackageLoader("frameskip.report", "templates"),
        autoescape=select_autoescape(["html"]),
        undefined=StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters["pct"] = lambda v: "–" if v is None or not np.isfinite(v) else f"{100 * v:.1f}%"
    env.filters["num"] = _num
    return env


def _num(value, digits: int = 3) -> str:
    if value is None:
        return "–"
    if isinstance(value, (int, np.integer)):
        return f"{int(value):,}"
    if not np.isfinite(value):
        return "–"
    return f"{float(value):.{digits}g}" if abs(value) < 1000 else f"{float(value):,.0f}"


def episode_page_name(episode: int) -> str:
    return f"episode-{int(episode):06d}.html"


def _save(fig, path: Path, dpi: int) -> str:
    fig.savefig(path, dpi=dpi)
    return f"img/{path.name}"


def build_report(
    cache,
    out: str | Path,
    *,
    dataset: Any = None,
    episodes: int | None = 12,
    seed: int = 0,
    ratios: Sequence[float] | None = None,
    camera: str | None = None,
    thumbnails: bool = True,
    max_thumbnails: int = 10,
    dpi: int = 90,
    progress: Progress | None = None,
    split: str | None = None,
) -> ReportResult:
    """Write the report of ``cache`` into the directory ``out`` (created; files replaced).

    Args:
        dataset: the dataset root or LeRobot repo id (default the one recorded in the
            manifest, found again by its repo id when it moved; see
            :func:`frameskip.report.dataset.dataset_root`): it gives tasks, gripper
            commands and thumbnails. Without it those are left out.
        episodes: how many episodes get a page, drawn without replacement with ``seed``
            (None: all). The summary always covers every episode.
        ratios: the ratios shown (default the cached ones below 1.0; others are pruned from
            the stored scores in memory).
        split: an RLDS dataset's split (default the one the cache records).
    """
    start = time.perf_counter()
    out = Path(out)
    (out / "img").mkdir(parents=True, exist_ok=True)
    report = progress or (lambda stage, done, total: None)
    ratios = sorted({float(r) for r in ratios}) if ratios else stats.default_ratios(cache)
    missing = [r for r in ratios if r not in cache.ratios]
    if missing:
        cache = cache.with_ratios(missing)
    link = open_dataset(cache, dataset, "videos" if thumbnails else "data", split)
    tasks = link.tasks() if link is not None else None
    manifest = cache.manifest
    sampled = stats.sample_episodes(cache.episodes, episodes, seed)

    steps = 4
    report("summary", 0, steps)
    summaries = stats.ratio_summaries(cache, ratios)
    img = out / "img"
    plots = {
        "achieved": _save(
            figures.achieved_figure({s.ratio: s.achieved for s in summaries}),
            img / "achieved.png",
            dpi,
        )
    }
    report("summary", 1, steps)
    gaps = {r: stats.gap_lengths(cache.view(r).indices, cache.view(r).offsets) for r in ratios}
    plots["gaps"] = _save(figures.gap_figure(gaps), img / "gaps.png", dpi)
    report("summary", 2, steps)
    names, corr, corr_frames = stats.cue_correlation(cache.all_scores(), seed=seed)
    plots["correlation"] = _save(
        figures.correlation_figure(names, corr), img / "correlation.png", dpi
    )
    report("summary", 3, steps)
    by_task = stats.retention_by_task(cache, tasks, ratios) if tasks is not None else None
    idle, idle_segments = stats.cache_idle(cache)
    idle_rows = {r["episode_index"]: r for r in idle_table(idle, idle_segments)}
    report("summary", 4, steps)

    env = _environment()
    pages: dict[int, Path] = {}
    episode_rows = []
    lengths = dict(zip(cache.episodes.tolist(), cache.lengths.tolist()))
    report("episodes", 0, sampled.size)
    for i, episode in enumerate(sampled.tolist()):
        fig = figures.inspect_figure(
            cache,
            episode,
            ratios,
            link=link,
            camera=camera,
            thumbnails=thumbnails,
            max_thumbnails=max_thumbnails,
        )
        image = _save(fig, img / f"episode-{episode:06d}.png", dpi)
        view = figures.episode_view(cache, episode, ratios)
        row = {
            "episode": episode,
            "page": episode_page_name(episode),
            "length": lengths[episode],
            "task": None if link is None else link.task(episode),
            "kept": [int(view.retained[r].size) for r in ratios],
            "forced": int(view.forced.size),
            "transitions": view.transitions.tolist(),
            "idle": idle_rows[episode],
            "image": image,
        }
        episode_rows.append(row)
        pages[episode] = out / row["page"]
        report("episodes", i + 1, sampled.size)

    common = {
        "title": f"FrameSkip report: {manifest['dataset'].get('name')}",
        "dataset": manifest["dataset"],
        "manifest": manifest,
        "ratios": ratios,
        "generated": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    for i, row in enumerate(episode_rows):
        neighbours = {
            "previous": episode_rows[i - 1]["page"] if i > 0 else None,
            "next": episode_rows[i + 1]["page"] if i + 1 < len(episode_rows) else None,
        }
        html = env.get_template("episode.html").render(
            **common,
            row=row,
            image=row["image"],
            **neighbours,
        )
        pages[row["episode"]].write_text(html, encoding="utf-8")

    failures = list(manifest.get("failures", []))
    summary = {
        "dataset": {
            k: manifest["dataset"].get(k)
            for k in ("name", "format", "root", "episodes", "frames", "fps", "camera_keys")
        },
        "preset": manifest["config"].get("preset"),
        "config_hash": manifest.get("config_hash"),
        "vac": manifest.get("vac", {}).get("label"),
        "ratios": [
            {
                "ratio": s.ratio,
                "kept_frames": s.kept_frames,
                "frame_weighted": s.frame_weighted,
                "mean": s.mean,
                "min": s.min,
                "max": s.max,
                "above_target": s.above_target,
                "gaps": s.gaps,
            }
            for s in summaries
        ],
        "correlation": {
            "cues": names,
            "frames": corr_frames,
            "matrix": [[None if not np.isfinite(v) else float(v) for v in row] for row in corr],
        },
        "tasks": None
        if by_task is None
        else [
            {
                "task": t.task,
                "episodes": t.episodes,
                "frames": t.frames,
                "kept": {str(r): k for r, k in t.kept.items()},
            }
            for t in by_task
        ],
        "failures": failures,
        "near_static": {
            **idle_summary(idle, idle_segments, top=0),
            "criterion": _idle_criterion(cache),
            "per_episode": list(idle_rows.values()),
        },
        "sampled_episodes": sampled.tolist(),
        "seed": seed,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default))

    constant = [
        stats.CUE_LABELS.get(n, n) for i, n in enumerate(names) if not np.isfinite(corr[i, i])
    ]
    html = env.get_template("index.html").render(
        **common,
        summaries=summaries,
        plots=plots,
        corr_names=[stats.CUE_LABELS.get(n, n) for n in names],
        corr=corr,
        corr_frames=corr_frames,
        constant_cues=constant,
        tasks=by_task,
        failures=failures,
        episode_rows=episode_rows,
        sampled=sampled.size,
        seed=seed,
        all_episodes=int(cache.episodes.size),
        facts=[*_facts(manifest, link), _idle_fact(idle, idle_segments, cache)],
        cue_notes=figures.cue_notes(cache),
    )
    index = out / "index.html"
    index.write_text(html, encoding="utf-8")
    seconds = time.perf_counter() - start
    logger.info(
        "report of %s: %d episode pages in %.1fs -> %s", cache.path, len(pages), seconds, index
    )
    return ReportResult(
        index=index,
        episode_pages=pages,
        sampled=sampled,
        seconds=seconds,
        dataset_mismatches=[] if link is None else list(link.mismatches),
    )


def _idle_criterion(cache) -> str:
    p = cache.config.pruning
    return (
        f"action change <= {p.idle_threshold:g} x the episode's 95th percentile, "
        f"in runs of >= {p.idle_min_run} frames"
    )


def _idle_fact(idle, segments, cache) -> tuple[str, str]:
    """The dataset section's near-static row: shares of all frames by run kind."""
    s = idle_summary(idle, segments, top=0)
    return (
        "near-static",
        f"{s['share']:.1%} of frames: head {s['head']:.1%}, tail {s['tail']:.1%}, internal "
        f"{s['internal']:.1%} ({_idle_criterion(cache)})",
    )


def _facts(manifest: dict, link) -> list[tuple[str, str]]:
    """(label, value) rows of the dataset section."""
    ds = manifest["dataset"]
    vac = manifest.get("vac") or {}
    prior = manifest.get("tpi_prior") or {}
    dims = manifest.get("gripper_dims")
    root = str(link.root) if link is not None else ds.get("root")
    if link is None:
        root = f"{root or 'unknown'} (not available: tasks and frames are left out)"
    return [
        ("name", str(ds.get("name"))),
        ("format", str(ds.get("format"))),
        ("root", root),
        ("episodes", _num(ds.get("episodes"))),
        ("frames", _num(ds.get("frames"))),
        ("fps", str(ds.get("fps") or "unknown")),
        ("cameras", ", ".join(ds.get("camera_keys") or []) or "none"),
        ("preset · config", f"{manifest['config'].get('preset')} · {manifest.get('config_hash')}"),
        ("VAC", vac.get("label") or "off: uniform"),
        ("TPI prior", str(prior.get("kind", "unknown"))),
        (
            "gripper dims",
            ", ".join(map(str, dims)) if dims else "none declared (fallback: action change)",
        ),
        (
            "cache",
            f"built {manifest.get('created', '?')}, FrameSkip {manifest.get('library_version')}",
        ),
    ]


def _json_default(value):
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
