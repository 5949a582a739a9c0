"""The ``frameskip`` command."""

from __future__ import annotations

import time

import click
import numpy as np
from rich.console import Console
from rich.table import Table

from frameskip import __version__
from frameskip.config import PRESETS, FrameSkipConfig, preset

DEFAULT_RATIOS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 1.0)


def _parse_ratios(text: str) -> list[float]:
    try:
        return [float(x) for x in text.replace(",", " ").split()]
    except ValueError:
        raise click.BadParameter(f"expected numbers like '0.1,0.2,1.0', got {text!r}") from None


def _load_config(preset_name: str, config_file: str | None) -> FrameSkipConfig:
    if config_file is None:
        return preset(preset_name)
    return FrameSkipConfig.load(config_file)


class _Group(click.Group):
    """Turns the library's ValueError / FileNotFoundError into a one-line CLI error."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except (ValueError, FileNotFoundError, KeyError) as err:
            raise click.ClickException(str(err).strip("'\"")) from None


@click.group(cls=_Group)
@click.version_option(__version__, prog_name="frameskip")
def main() -> None:
    """Score robot-demonstration frames and keep the informative ones."""


@main.command()
@click.option("--trajectories", "-n", default=32, show_default=True, help="How many.")
@click.option("--seed", default=0, show_default=True)
@click.option("--ratios", default=",".join(map(str, DEFAULT_RATIOS)), show_default=True)
@click.option("--preset", "preset_name", type=click.Choice(PRESETS), default="full")
@click.option("--config", "config_file", type=click.Path(exists=True, dir_okay=False))
def demo(trajectories: int, seed: int, ratios: str, preset_name: str, config_file: str | None):
    """Score and prune built-in synthetic pick-and-place trajectories; print a summary."""
    from frameskip.api import score_and_prune_batch
    from frameskip.synthetic import make_set

    cfg = _load_config(preset_name, config_file)
    data = make_set(trajectories, seed=seed)
    start = time.perf_counter()
    result = score_and_prune_batch(
        data.actions,
        data.lengths,
        _parse_ratios(ratios),
        gripper_dims=data.gripper_dims,
        config=cfg,
    )
    elapsed = time.perf_counter() - start
    console = Console()
    table = Table(
        title=f"{cfg.preset}: {trajectories} synthetic trajectories, "
        f"{int(data.lengths.sum())} frames (config {cfg.hash()})"
    )
    for col in ("ratio", "kept frames", "achieved (mean)", "achieved (max)", "grasp+release kept"):
        table.add_column(col, justify="right")
    offsets = np.concatenate([[0], np.cumsum(data.lengths)])
    for ratio in result.ratios:
        view = result[ratio]
        kept_events = 0
        for i in range(len(data.lengths)):
            kept_events += np.isin(data.events[i], view.trajectory(i)).sum()
        table.add_row(
            f"{ratio:g}",
            f"{view.indices.size}",
            f"{view.achieved.mean():.3f}",
            f"{view.achieved.max():.3f}",
            f"{kept_events}/{data.events.size}",
        )
    console.print(table)
    console.print(
        f"scored and pruned in {elapsed * 1000:.1f} ms "
        f"({offsets[-1] / max(elapsed, 1e-9) / 1e6:.1f} M frames/s)"
    )
