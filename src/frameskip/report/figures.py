"""Matplotlib figures: the per-episode timeline and the report's summary plots.

Every function returns a :class:`matplotlib.figure.Figure` drawn on an Agg canvas (no
pyplot, no display, no global state), so callers save it with ``fig.savefig(path)`` and tests
inspect its axes and artists. Artists carry ``gid`` values to find them:

* axes ``scores``, ``contact``, ``retained``, ``thumbnail-<t>``, ``thumbnail-note``;
* lines ``cue-avi``, ``cue-vac``, ``cue-tpi``, ``cue-combined``; ``transition`` lines;
* collections ``kept-<ratio>`` and ``forced-<ratio>`` (their offsets are the frames).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import ConnectionPatch
from matplotlib.transforms import blended_transform_factory

from frameskip.report.stats import CUE_LABELS, default_ratios
from frameskip.scoring import FrameScores
from frameskip.segments import Segments
from frameskip.selection import forced_mask, has_forced_set

logger = logging.getLogger(__name__)

COLORS = {
    "avi": "#3b75af",
    "vac": "#4f9d5d",
    "tpi": "#8c6bb1",
    "combined": "#222222",
    "kept": "#6a8fc7",
    "forced": "#e07b39",
    "transition": "#c8323c",
    "connector": "#9aa4b1",
}
RATIO_COLORS = ("#3b75af", "#e07b39", "#4f9d5d", "#c8323c", "#8c6bb1", "#8c564b", "#d17fbf")


def _new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


# -- the episode timeline -------------------------------------------------------------------------


@dataclass(frozen=True)
class EpisodeView:
    """What the timeline of one episode shows (all timesteps within the episode)."""

    episode: int
    length: int
    scores: FrameScores
    retained: dict[float, np.ndarray]
    """ratio -> sorted retained timesteps."""
    forced: np.ndarray
    """Sorted timesteps of the forced set (empty when the config forces nothing)."""
    transitions: np.ndarray
    """Sorted timesteps of gripper transitions."""
    task: str | None = None
    fps: float | None = None
    preset: str | None = None
    cue_notes: Mapping[str, str] | None = None
    """cue -> a note for its legend label, e.g. ``{"vac": "off: uniform"}``."""
    gripper_command: np.ndarray | None = None
    """(T,) the gripper action from the dataset, when it was read."""


def forced_frames(cache, scores: FrameScores) -> np.ndarray:
    """Sorted timesteps every view of the episode keeps (frame 0, frame T-1, gripper
    transitions and the top action-change fraction), or none when the cache's config does not
    preserve them (or selects at random)."""
    cfg = cache.config
    if not has_forced_set(cfg):
        return np.zeros(0, dtype=np.int64)
    t = len(scores)
    mask = forced_mask(
        None,
        Segments.from_lengths([t], [int(scores.segments.episode_indices[0])]),
        gripper_dims=None,
        fraction=cfg.pruning.action_change_fraction,
        transition_tol=cfg.importance.gripper_transition_tol,
        change=np.asarray(scores.action_change, dtype=np.float64),
        transitions=np.asarray(scores.transitions, dtype=bool),
    )
    return np.flatnonzero(mask).astype(np.int64)


def cue_notes(cache) -> dict[str, str]:
    """Legend notes: cues left out of ``combined`` by the config, and a uniform VAC."""
    imp = cache.config.importance
    notes = {}
    for cue, used in (("avi", imp.use_avi), ("vac", imp.use_vac), ("tpi", imp.use_tpi)):
        if not used:
            notes[cue] = "not in combined"
    vac = cache.manifest.get("vac", {})
    if vac.get("key", {}).get("encoder", "off") == "off" and "vac" not in notes:
        notes["vac"] = "off: uniform"
    return notes


def episode_view(
    cache,
    episode: int,
    ratios: Sequence[float] | None = None,
    *,
    task: str | None = None,
    gripper_command: np.ndarray | None = None,
) -> EpisodeView:
    """Collect the timeline data of ``episode`` from ``cache``.

    ``ratios`` default to the cached ratios below 1.0; a ratio the cache lacks is pruned from
    its stored scores in memory (``Cache.with_ratios``; nothing is written).
    """
    chosen = sorted({float(r) for r in ratios}) if ratios else default_ratios(cache)
    missing = [r for r in chosen if r not in cache.ratios]
    if missing:
        logger.info("pruning ratios %s from the stored scores (not cached)", missing)
        cache = cache.with_ratios(missing)
    scores = cache.scores(episode)
    pos = cache.position(episode)
    return EpisodeView(
        episode=int(episode),
        length=int(cache.lengths[pos]),
        scores=scores,
        retained={r: np.asarray(cache.retained(episode, r)) for r in chosen},
        forced=forced_frames(cache, scores),
        transitions=np.flatnonzero(np.asarray(scores.transitions)).astype(np.int64),
        task=task,
        fps=cache.manifest.get("dataset", {}).get("fps"),
        preset=cache.manifest.get("config", {}).get("preset"),
        cue_notes=cue_notes(cache),
        gripper_command=gripper_command,
    )


@dataclass(frozen=True)
class Thumbnails:
    """Decoded frames shown under the timeline: ``images[i]`` is timestep ``frames[i]``,
    retained at ``ratio``."""

    ratio: float
    frames: np.ndarray
    images: np.ndarray


def thumbnail_frames(
    view: EpisodeView, max_count: int = 10, ratio: float | None = None
) -> tuple[float, np.ndarray]:
    """(ratio, timesteps) of the thumbnails: the frames retained at ``ratio`` (default the
    smallest shown), thinned to ``max_count``. Gripper transitions are kept first, the rest
    spread evenly over the episode."""
    ratio = min(view.retained) if ratio is None else float(ratio)
    kept = np.asarray(view.retained[ratio], dtype=np.int64)
    if max_count <= 0 or kept.size == 0:
        return ratio, kept[:0]
    if kept.size <= max_count:
        return ratio, kept
    must = np.intersect1d(kept, view.transitions)[:max_count]
    rest = np.setdiff1d(kept, must)
    n_more = max_count - must.size
    if n_more > 0 and rest.size:
        pick = np.unique(np.round(np.linspace(0, rest.size - 1, n_more)).astype(np.int64))
        must = np.union1d(must, rest[pick])
    return ratio, np.sort(must)


def _ratio_label(ratio: float, kept: int, length: int) -> str:
    return f"r={ratio:g}  ({kept}/{length})"


def episode_figure(
    view: EpisodeView,
    thumbnails: Thumbnails | None = None,
    *,
    note: str | None = None,
    width: float = 12.0,
) -> Figure:
    """The timeline of one episode.

    Rows, sharing the frame axis: the normalised cue curves (AVI, VAC, TPI and combined scaled
    to its maximum); a contact strip (the gripper command from the dataset when known, else the
    gripper change g(t)); one row of marks per ratio (forced keeps in their own colour); and,
    with ``thumbnails``, the decoded retained frames joined to their place on the timeline.
    Gripper transitions are vertical lines through the timeline rows. ``note`` is shown where
    the thumbnails would be (e.g. why there are none).
    """
    t_len = view.length
    x = np.arange(t_len)
    ratios = sorted(view.retained, reverse=True)  # largest at the top, the thumbnails' last
    n_rows = len(ratios)
    thumbs = thumbnails if thumbnails is not None and thumbnails.frames.size > 0 else None
    thumb_h = 0.0
    if thumbs is not None:
        n = thumbs.frames.size
        h, w = thumbs.images.shape[1:3]
        thumb_h = min(2.0, (width / max(n, 6)) * 0.9 * h / w + 0.3)
    elif note:
        thumb_h = 0.35
    heights = [2.6, 0.42, 0.34 * n_rows + 0.5] + ([thumb_h] if thumb_h else [])
    fig = _new_figure(width, sum(heights) + 1.0)
    fig.get_layout_engine().set(h_pad=0.04, hspace=0.02)  # type: ignore[union-attr,call-arg]
    grid = fig.add_gridspec(len(heights), 1, height_ratios=heights)

    ax = fig.add_subplot(grid[0])
    ax.set_gid("scores")
    handles = _draw_cues(ax, view, x)
    ax.set_ylim(-0.05, 1.12)
    ax.set_ylabel("score")
    ax.grid(alpha=0.25, lw=0.6)
    ax.tick_params(labelbottom=False)
    strip = fig.add_subplot(grid[1], sharex=ax)
    strip.set_gid("contact")
    _draw_contact(strip, view)
    strip.set_yticks([])
    strip.tick_params(labelbottom=False)

    rows = fig.add_subplot(grid[2], sharex=ax)
    rows.set_gid("retained")
    _draw_retained(rows, view, ratios)
    rows.set_yticks(range(n_rows))
    rows.set_yticklabels(
        [_ratio_label(r, view.retained[r].size, t_len) for r in ratios], fontsize=8
    )
    rows.set_ylim(n_rows - 0.45, -0.55)
    rows.set_xlim(-0.5, t_len - 0.5)
    rows.set_xlabel("frame")
    rows.grid(axis="x", alpha=0.25, lw=0.6)
    for spine in ("top", "right"):
        rows.spines[spine].set_visible(False)

    for target in (ax, strip, rows):
        for t in view.transitions.tolist():
            target.axvline(t, color=COLORS["transition"], lw=1.1, ls=(0, (4, 2)), gid="transition")
    handles += [
        Line2D([], [], color=COLORS["kept"], marker="|", ls="", ms=10, mew=1.5, label="kept"),
        Line2D(
            [], [], color=COLORS["forced"], marker="|", ls="", ms=11, mew=2.6, label="forced keep"
        ),
        Line2D(
            [], [], color=COLORS["transition"], lw=1.1, ls=(0, (4, 2)), label="gripper transition"
        ),
    ]
    ax.legend(
        handles=handles,
        loc="lower center",
        bbox_to_anchor=(0.5, 1.0),
        ncol=len(handles),
        frameon=False,
        fontsize=8,
        handlelength=1.8,
        columnspacing=1.4,
    )

    fig.suptitle(_title(view), fontsize=10, linespacing=1.5)

    if thumbs is not None:
        _draw_thumbnails(fig, grid[3], rows, thumbs, view)
    elif note:
        nax = fig.add_subplot(grid[3])
        nax.set_gid("thumbnail-note")
        nax.axis("off")
        nax.text(0.5, 0.5, note, ha="center", va="center", fontsize=8, color="#555555")
    return fig


def _draw_cues(ax, view: EpisodeView, x: np.ndarray) -> list:
    """The cue curves and the combined score (scaled to its maximum); their legend handles."""
    notes = dict(view.cue_notes or {})
    handles = []
    for cue in ("avi", "vac", "tpi"):
        label = CUE_LABELS[cue] + (f" ({notes[cue]})" if cue in notes else "")
        faint = cue in notes
        (line,) = ax.plot(
            x,
            np.asarray(getattr(view.scores, cue), dtype=np.float64),
            color=COLORS[cue],
            lw=1.3,
            alpha=0.45 if faint else 0.95,
            ls="--" if cue == "tpi" else "-",
            label=label,
            gid=f"cue-{cue}",
        )
        handles.append(line)
    combined = np.asarray(view.scores.combined, dtype=np.float64)
    top = float(combined.max()) if combined.size else 0.0
    (line,) = ax.plot(
        x,
        combined / top if top > 0 else combined,
        color=COLORS["combined"],
        lw=2.0,
        label="combined (÷ max)",
        gid="cue-combined",
    )
    handles.append(line)
    return handles


def _draw_contact(strip, view: EpisodeView) -> None:
    """The gripper command from the dataset when known, else the gripper change g(t)."""
    t_len = view.length
    if view.gripper_command is not None:
        values = np.asarray(view.gripper_command, dtype=np.float64)
        lo, hi = float(values.min()), float(values.max())
        values = (values - lo) / (hi - lo) if hi > lo else np.zeros_like(values)
        strip.imshow(
            values[None, :],
            aspect="auto",
            cmap="Greys",
            vmin=0,
            vmax=1.25,
            interpolation="nearest",
            extent=(-0.5, t_len - 0.5, 0, 1),
        )
        strip.set_ylabel("gripper\ncommand", rotation=0, ha="right", va="center", fontsize=8)
    else:
        g = np.asarray(view.scores.gripper, dtype=np.float64)
        strip.imshow(
            g[None, :],
            aspect="auto",
            cmap="Reds",
            vmin=0,
            vmax=max(1e-9, float(g.max()) if g.size else 1.0),
            interpolation="nearest",
            extent=(-0.5, t_len - 0.5, 0, 1),
        )
        strip.set_ylabel("gripper\nchange", rotation=0, ha="right", va="center", fontsize=8)


def _draw_retained(rows, view: EpisodeView, ratios: list[float]) -> None:
    """One row of marks per ratio; forced keeps in their own colour."""
    forced = set(view.forced.tolist())
    first = True
    for y, ratio in enumerate(ratios):
        kept = np.asarray(view.retained[ratio], dtype=np.int64)
        is_forced = np.fromiter((t in forced for t in kept.tolist()), bool, kept.size)
        rows.scatter(
            kept[~is_forced],
            np.full(int((~is_forced).sum()), y),
            marker="|",
            s=150,
            linewidths=1.5,
            color=COLORS["kept"],
            label="kept" if first else None,
            gid=f"kept-{ratio:g}",
        )
        rows.scatter(
            kept[is_forced],
            np.full(int(is_forced.sum()), y),
            marker="|",
            s=190,
            linewidths=2.6,
            color=COLORS["forced"],
            label="forced keep" if first else None,
            gid=f"forced-{ratio:g}",
        )
        first = False


def _title(view: EpisodeView) -> str:
    t_len = view.length
    title = f"Episode {view.episode}  ·  {t_len} frames"
    if view.fps:
        title += f" ({t_len / float(view.fps):.1f} s)"
    if view.task:
        title += f"  ·  task: {view.task}"
    subtitle = []
    if view.preset:
        subtitle.append(f"preset {view.preset}")
    subtitle.append(f"{len(view.forced)} forced keeps, {len(view.transitions)} gripper transitions")
    return title + "\n" + "  ·  ".join(subtitle)


def _draw_thumbnails(fig, cell, rows_ax, thumbs: Thumbnails, view: EpisodeView) -> None:
    n = int(thumbs.frames.size)
    sub = cell.subgridspec(1, max(n, 6), wspace=0.06)
    start = (max(n, 6) - n) // 2
    forced = set(view.forced.tolist())
    transitions = set(view.transitions.tolist())
    for i, (t, image) in enumerate(zip(thumbs.frames.tolist(), thumbs.images)):
        tax = fig.add_subplot(sub[start + i])
        tax.set_gid(f"thumbnail-{t}")
        tax.imshow(image, interpolation="nearest")
        tax.set_xticks([])
        tax.set_yticks([])
        color = (
            COLORS["transition"]
            if t in transitions
            else COLORS["forced"]
            if t in forced
            else COLORS["kept"]
        )
        for spine in tax.spines.values():
            spine.set_edgecolor(color)
            spine.set_linewidth(2.2)
        tax.set_title(f"t={t}", fontsize=8, pad=2, color="#333333")
        if i == 0:
            tax.text(
                -0.12,
                0.5,
                f"kept at\nr={thumbs.ratio:g}",
                transform=tax.transAxes,
                ha="right",
                va="center",
                fontsize=8,
                color="#333333",
            )
        con = ConnectionPatch(
            xyA=(t, 0.0),
            coordsA=blended_transform_factory(rows_ax.transData, rows_ax.transAxes),
            xyB=(0.5, 1.0),
            coordsB=tax.transAxes,
            color=COLORS["connector"],
            lw=0.7,
            alpha=0.8,
        )
        con.set_in_layout(False)
        fig.add_artist(con)


def inspect_figure(
    cache,
    episode: int,
    ratios: Sequence[float] | None = None,
    *,
    link=None,
    camera: str | None = None,
    thumbnails: bool = True,
    max_thumbnails: int = 10,
    thumbnail_ratio: float | None = None,
    width: float = 12.0,
) -> Figure:
    """The timeline of ``episode`` with, when ``link`` (a
    :class:`frameskip.report.dataset.DatasetLink`) is given, its task, the gripper command and
    thumbnails of the frames kept at the smallest ratio decoded from ``camera`` (default the
    dataset's first; ``thumbnail_ratio`` picks another shown ratio). A decoding failure is logged
    and noted in the figure, never raised."""
    from frameskip.visual.frames import FrameError

    if thumbnail_ratio is not None and ratios is not None:
        ratios = sorted({*map(float, ratios), float(thumbnail_ratio)})
    view = episode_view(
        cache,
        episode,
        ratios,
        task=None if link is None else link.task(episode),
        gripper_command=None if link is None else link.gripper_command(episode),
    )
    thumbs, note = None, None
    if thumbnails and max_thumbnails > 0:
        if link is None:
            note = "no dataset given (--dataset ROOT) and none recorded: no thumbnails"
        elif not link.camera_keys:
            note = f"the dataset {link.root.name} has no camera: no thumbnails"
        else:
            if thumbnail_ratio is not None and float(thumbnail_ratio) not in view.retained:
                raise ValueError(
                    f"thumbnail ratio {thumbnail_ratio} is not one of the shown ratios "
                    f"{sorted(view.retained)}"
                )
            ratio, frames = thumbnail_frames(view, max_thumbnails, thumbnail_ratio)
            try:
                if frames.size:
                    thumbs = Thumbnails(ratio, frames, link.frames(episode, frames, camera))
            except (FrameError, ValueError, OSError) as err:
                logger.warning("episode %d: no thumbnails: %s", episode, err)
                note = f"thumbnails unavailable: {err}"
    return episode_figure(view, thumbs, note=note, width=width)


# -- summary plots --------------------------------------------------------------------------------


def _ratio_color(i: int) -> str:
    return RATIO_COLORS[i % len(RATIO_COLORS)]


def achieved_figure(achieved: Mapping[float, np.ndarray], width: float = 6.4) -> Figure:
    """Histogram of per-episode achieved ratios, one step outline per target ratio (with the
    target as a dotted line)."""
    fig = _new_figure(width, 3.0)
    ax = fig.add_subplot()
    ax.set_gid("achieved")
    bins = np.linspace(0, 1, 101).tolist()
    for i, (ratio, values) in enumerate(sorted(achieved.items())):
        color = _ratio_color(i)
        ax.hist(
            np.asarray(values),
            bins=bins,
            histtype="stepfilled",
            alpha=0.35,
            color=color,
            edgecolor=color,
            label=f"r={ratio:g}",
        )
        ax.axvline(ratio, color=color, ls=":", lw=1.2)
    ax.set_xlabel("achieved ratio per episode (|kept| / T); dotted: target")
    ax.set_ylabel("episodes")
    ax.set_xlim(0, 1.0)
    ax.legend(frameon=False, fontsize=8)
    ax.grid(alpha=0.25, lw=0.6)
    return fig


def gap_figure(gaps: Mapping[float, np.ndarray], width: float = 6.4) -> Figure:
    """Distribution of gap lengths between consecutive retained frames per ratio."""
    fig = _new_figure(width, 3.0)
    ax = fig.add_subplot()
    ax.set_gid("gaps")
    biggest = max((int(np.max(g)) for g in gaps.values() if np.size(g)), default=1)
    if biggest <= 80:
        bins = np.arange(0.5, biggest + 1.5).tolist()
    else:
        bins = (np.unique(np.round(np.geomspace(1, biggest + 1, 60))) - 0.5).tolist()
        ax.set_xscale("log")
    for i, (ratio, values) in enumerate(sorted(gaps.items())):
        if np.size(values) == 0:
            continue
        ax.hist(
            np.asarray(values),
            bins=bins,
            histtype="step",
            lw=1.6,
            color=_ratio_color(i),
            label=f"r={ratio:g} (median {np.median(values):g})",
        )
    ax.set_xlabel("gap between consecutive retained frames (frames)")
    ax.set_ylabel("gaps")
    ax.legend(frameon=False, fontsize=8)
    ax.grid(alpha=0.25, lw=0.6)
    return fig


def correlation_figure(names: Sequence[str], matrix: np.ndarray, width: float = 4.6) -> Figure:
    """Heat map of the cue correlation matrix; a constant cue's cells read "n/a"."""
    fig = _new_figure(width, width * 0.82)
    ax = fig.add_subplot()
    ax.set_gid("correlation")
    masked = np.ma.masked_invalid(np.asarray(matrix, dtype=np.float64))
    cmap = matplotlib.colormaps["RdBu_r"].with_extremes(bad="#eeeeee")
    image = ax.imshow(masked, cmap=cmap, vmin=-1, vmax=1)
    labels = [CUE_LABELS.get(n, n) for n in names]
    ax.set_xticks(range(len(names)), labels, rotation=30, ha="right", fontsize=8)
    ax.set_yticks(range(len(names)), labels, fontsize=8)
    for i in range(len(names)):
        for j in range(len(names)):
            v = matrix[i, j]
            text = "n/a" if not np.isfinite(v) else f"{v:.2f}"
            color = "white" if np.isfinite(v) and abs(v) > 0.6 else "#222222"
            ax.text(j, i, text, ha="center", va="center", fontsize=8, color=color)
    fig.colorbar(image, ax=ax, shrink=0.8, label="Pearson r")
    return fig


def comparison_figure(comparison, width: float = 6.4) -> Figure:
    """Per-episode Jaccard overlap of two caches per ratio (points, with a box), and the
    pooled overall overlap (a diamond)."""
    ratios = list(comparison.ratios)
    fig = _new_figure(width, 3.2)
    ax = fig.add_subplot()
    ax.set_gid("comparison")
    data = [comparison.agreements[r].per_episode for r in ratios]
    ax.boxplot(data, positions=range(len(ratios)), widths=0.5, showfliers=False)
    rng = np.random.default_rng(0)
    for i, values in enumerate(data):
        jitter = rng.uniform(-0.15, 0.15, size=np.size(values))
        ax.scatter(i + jitter, values, s=10, alpha=0.5, color=_ratio_color(i), lw=0)
    overall = [comparison.agreements[r].overall for r in ratios]
    ax.scatter(
        range(len(ratios)),
        overall,
        marker="D",
        s=45,
        color="black",
        zorder=3,
        label="overall (pooled)",
        gid="overall",
    )
    ax.set_xticks(range(len(ratios)), [f"r={r:g}" for r in ratios])
    ax.set_ylim(-0.03, 1.03)
    ax.set_ylabel("Jaccard overlap per episode")
    ax.set_title(f"A: {comparison.name_a}  vs  B: {comparison.name_b}", fontsize=9)
    ax.legend(frameon=False, fontsize=8, loc="lower right")
    ax.grid(alpha=0.25, lw=0.6, axis="y")
    return fig


__all__ = [
    "EpisodeView",
    "Thumbnails",
    "achieved_figure",
    "comparison_figure",
    "correlation_figure",
    "cue_notes",
    "episode_figure",
    "episode_view",
    "forced_frames",
    "gap_figure",
    "inspect_figure",
    "thumbnail_frames",
]
