"""Configurations of the Meta-World harness: what is collected, trained, evaluated and run.

Two named configurations ship: ``default`` (the published run; sized to finish within
90 minutes on a 2-core CPU machine) and ``smoke`` (one task, a few hundred steps, a few
episodes; checks the pipeline end to end in CI, not the result). Every field can be
overridden from the command line or :meth:`BenchConfig.replace`.

A run is one (variant, retention ratio, warmup, optimiser steps, training seed) cell; its
identity (:meth:`RunSpec.key`) plus the digests of the training and evaluation settings
decide whether a stored result can be reused.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

FULL_FRAME = "full-frame"
VARIANTS: tuple[str, ...] = (
    FULL_FRAME,
    "random",
    "avi",
    "avi+tpi",
    "avi+vac",
    "avi+vac+tpi",
    "full",
)
"""Table 5's rows: the full-frame baseline and the library's presets."""

DEFAULT_TASKS: tuple[str, ...] = (
    "pick-place-v3",
    "assembly-v3",
    "shelf-place-v3",
    "bin-picking-v3",
)
"""Four grasp-and-carry tasks; with the release tail each demonstration has a grasp and a
release."""


def digest(data: Any) -> str:
    """Stable 16-hex digest of a JSON-serialisable value."""
    blob = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class CollectSpec:
    """How demonstrations are recorded.

    Attributes:
        tasks: Meta-World v3 environment names.
        demos_per_task: successful demonstrations kept per task.
        seed: demonstration ``k`` of a task uses variant seed ``seed + k`` (attempts that
            fail are skipped and the next seed is tried; evaluation seeds start at 1000).
        noise: std of Gaussian noise added to the executed xyz action (units of the
            [-1, 1] action); the clean expert action is recorded. The gripper stays clean.
        max_steps: an attempt that has not succeeded after this many steps is dropped.
        tail: steps recorded after the first success: the gripper opens (release) and the
            hand retreats upward. 0 ends the demonstration at the success step.
        pause_rate: expected number of teleoperation-like pauses per demonstration
            (Poisson, seeded): the hand holds still (zero xyz, gripper held) for
            ``pause_len`` steps. 0 gives the plain scripted-expert regime.
        pause_len: (min, max) steps of one pause, inclusive.
        image_size: square camera resolution in pixels (64-128).
        camera: Meta-World camera; ``corner2`` rendered upright (both axes flipped).
        fps: dataset frame rate (Meta-World steps at 80 Hz: 5 MuJoCo steps of 2.5 ms).
        annotate_fraction: share of episodes (at least one) whose stage events are written
            as stage annotations for the GMM progress prior.
    """

    tasks: tuple[str, ...] = DEFAULT_TASKS
    demos_per_task: int = 6
    seed: int = 0
    noise: float = 0.2
    max_steps: int = 200
    tail: int = 10
    pause_rate: float = 0.0
    pause_len: tuple[int, int] = (5, 15)
    image_size: int = 64
    camera: str = "corner2"
    fps: int = 80
    annotate_fraction: float = 0.05

    def validate(self) -> None:
        if not self.tasks:
            raise ValueError("collect.tasks must name at least one Meta-World task")
        if self.demos_per_task < 1:
            raise ValueError("collect.demos_per_task must be >= 1")
        if not 16 <= self.image_size <= 256:
            raise ValueError("collect.image_size must be in [16, 256] pixels")
        if self.noise < 0 or self.pause_rate < 0 or self.tail < 0:
            raise ValueError("collect.noise, pause_rate and tail must be >= 0")
        lo, hi = self.pause_len
        if not 1 <= lo <= hi:
            raise ValueError("collect.pause_len must be (min, max) with 1 <= min <= max")
        if not 0 < self.annotate_fraction <= 1:
            raise ValueError("collect.annotate_fraction must be in (0, 1]")

    @property
    def regime(self) -> str:
        """``scripted`` or ``teleop-like`` (with pauses)."""
        return "teleop-like" if self.pause_rate > 0 else "scripted"


@dataclass(frozen=True)
class TrainSpec:
    """The policy and its optimiser (the step budget is per run, see :class:`RunSpec`).

    Attributes:
        batch_size: frames per mini-batch (every variant, every step).
        lr: AdamW peak learning rate; cosine decay to 10% over the run's steps.
        weight_decay: AdamW weight decay.
        hidden, layers: width and depth of the velocity-field MLP (the observation encoder
            has two layers of the same width).
        task_dim: task-embedding width.
        chunk: actions predicted per inference (action chunk length H).
        flow_steps: Euler steps of the flow at inference.
        grad_clip: gradient-norm clip.
    """

    batch_size: int = 128
    lr: float = 1e-3
    weight_decay: float = 1e-4
    hidden: int = 256
    layers: int = 3
    task_dim: int = 32
    chunk: int = 8
    flow_steps: int = 10
    grad_clip: float = 1.0


@dataclass(frozen=True)
class EvalSpec:
    """Closed-loop evaluation.

    Attributes:
        episodes: evaluation episodes per task.
        seed: episode ``j`` of a task uses variant seed ``seed + j`` (disjoint from the
            demonstrations' seeds) and the same seed for the policy's flow noise.
        horizon: steps before an episode counts as a failure (the cap).
        horizon_factor: a task's horizon is ``min(horizon, ceil(horizon_factor * L))`` with
            L the longest demonstration's steps to success for that task (0: ``horizon``).
        execute: actions of each predicted chunk executed before re-planning.
        n_envs: environments stepped in lockstep per task (batched policy calls).
    """

    episodes: int = 50
    seed: int = 1000
    horizon: int = 200
    horizon_factor: float = 1.5
    execute: int = 4
    n_envs: int = 10


@dataclass(frozen=True)
class RunSpec:
    """One training run: a variant at a retention ratio, warmup, step budget and seed."""

    variant: str
    ratio: float
    warmup: int
    steps: int
    seed: int

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; valid: {', '.join(VARIANTS)}")
        if self.variant == FULL_FRAME and self.ratio != 1.0:
            raise ValueError("the full-frame variant trains at ratio 1.0")

    @classmethod
    def make(cls, variant: str, ratio: float, warmup: int, steps: int, seed: int) -> RunSpec:
        """Canonical spec: ratio 1.0 is the full-frame baseline whatever the variant."""
        if float(ratio) >= 1.0 or variant == FULL_FRAME:
            return cls(FULL_FRAME, 1.0, 0, int(steps), int(seed))
        return cls(variant, float(ratio), int(warmup), int(steps), int(seed))

    @property
    def run_id(self) -> str:
        name = self.variant.replace("+", "_")
        return f"{name}-r{self.ratio:g}-w{self.warmup}-s{self.steps}-seed{self.seed}"

    def key(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class BenchConfig:
    """A full harness configuration (see the module docstring).

    Attributes:
        variants: Table 5's rows (at ``pruned_ratio``).
        pruned_ratio: retention ratio of the pruned mini-batches in Table 5.
        sweep_ratios: Table 3's rows (preset ``sweep_variant``; 1.0 is full-frame).
        budgets: optimiser-step budgets; Table 5 is run at each.
        sweep_budgets: budgets at which the retention sweep (Table 3) runs.
        warmup_fraction: full-frame warmup as a share of the step budget.
        warmup_sweep: optional warmup shares for ``sweep_variant`` at ``pruned_ratio``.
        pruned_batches, full_batches: the schedule after warmup (5:1).
        seeds: training seeds (same seed = same initialisation and sampler order).
        seeds_per_budget: ``(steps, n)`` pairs: that budget uses only the first n seeds.
        tpi_prior: ``gmm`` (fitted to the collected stage annotations) or ``gaussian``.
        vac: VAC encoder passed to ``Cache.build`` for variants that use VAC
            (``pixels``, ``dinov2``, or None for uniform VAC).
        workers: runs trained in parallel (one torch thread each).
        cache_ratios: ratios every cache holds.
    """

    name: str = "default"
    collect: CollectSpec = field(default_factory=CollectSpec)
    train: TrainSpec = field(default_factory=TrainSpec)
    eval: EvalSpec = field(default_factory=EvalSpec)
    variants: tuple[str, ...] = VARIANTS
    pruned_ratio: float = 0.2
    sweep_variant: str = "full"
    sweep_ratios: tuple[float, ...] = (0.1, 0.2, 0.3, 0.5, 1.0)
    budgets: tuple[int, ...] = (1000, 4000)
    sweep_budgets: tuple[int, ...] = (1000,)
    seeds_per_budget: tuple[tuple[int, int], ...] = ()
    warmup_fraction: float = 0.2
    warmup_sweep: tuple[float, ...] = ()
    pruned_batches: int = 5
    full_batches: int = 1
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    tpi_prior: str = "gmm"
    vac: str | None = "pixels"
    workers: int = 2
    cache_ratios: tuple[float, ...] = (0.1, 0.2, 0.3, 0.5, 1.0)

    def __post_init__(self) -> None:
        self.collect.validate()
        for v in self.variants:
            if v not in VARIANTS:
                raise ValueError(f"unknown variant {v!r}; valid: {', '.join(VARIANTS)}")
        if self.sweep_variant not in VARIANTS[1:]:
            raise ValueError(f"sweep_variant must be a preset, got {self.sweep_variant!r}")
        if self.tpi_prior not in ("gmm", "gaussian"):
            raise ValueError("tpi_prior must be 'gmm' or 'gaussian'")
        if not self.seeds or not self.budgets:
            raise ValueError("at least one seed and one budget are needed")
        if not 0 <= self.warmup_fraction < 1:
            raise ValueError("warmup_fraction must be in [0, 1)")
        needed = {self.pruned_ratio, *self.sweep_ratios}
        missing = sorted(r for r in needed if r < 1.0 and r not in self.cache_ratios)
        if missing:
            raise ValueError(f"ratios {missing} are trained on but not in cache_ratios")

    # -- the plan ----------------------------------------------------------------------------
    def warmup_steps(self, steps: int, fraction: float | None = None) -> int:
        return int(round(steps * (self.warmup_fraction if fraction is None else fraction)))

    def seeds_for(self, steps: int) -> tuple[int, ...]:
        """Training seeds of a budget (all, or the first n of ``seeds_per_budget``)."""
        for budget, n in self.seeds_per_budget:
            if int(budget) == int(steps):
                return tuple(self.seeds[: int(n)])
        return tuple(self.seeds)

    def runs(self) -> list[RunSpec]:
        """Every run of the configuration, deduplicated, in a stable order."""
        out: dict[str, RunSpec] = {}

        def add(variant: str, ratio: float, steps: int, seed: int, fraction=None) -> None:
            spec = RunSpec.make(variant, ratio, self.warmup_steps(steps, fraction), steps, seed)
            out.setdefault(spec.run_id, spec)

        for steps in self.budgets:
            for seed in self.seeds_for(steps):
                for variant in self.variants:
                    add(variant, self.pruned_ratio, steps, seed)
        for steps in self.sweep_budgets:
            for seed in self.seeds_for(steps):
                for ratio in self.sweep_ratios:
                    add(self.sweep_variant, ratio, steps, seed)
                for fraction in self.warmup_sweep:
                    add(self.sweep_variant, self.pruned_ratio, steps, seed, fraction)
        return list(out.values())

    # -- identity ----------------------------------------------------------------------------
    def collect_key(self) -> dict:
        return dataclasses.asdict(self.collect)

    def result_key(self) -> dict:
        """Settings that change a run's result besides its :class:`RunSpec` and the data."""
        return {
            "train": dataclasses.asdict(self.train),
            "eval": dataclasses.asdict(self.eval),
            "pruned_batches": self.pruned_batches,
            "full_batches": self.full_batches,
            "tpi_prior": self.tpi_prior,
            "vac": self.vac,
        }

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def replace(self, **changes: Any) -> BenchConfig:
        return dataclasses.replace(self, **changes)


def _smoke() -> BenchConfig:
    return BenchConfig(
        name="smoke",
        collect=CollectSpec(tasks=("pick-place-v3",), demos_per_task=4, image_size=64),
        train=TrainSpec(batch_size=64, hidden=64, chunk=8, flow_steps=4),
        eval=EvalSpec(episodes=5, horizon=100, n_envs=5),
        variants=(FULL_FRAME, "random", "avi+vac", "full"),
        budgets=(200,),
        sweep_budgets=(200,),
        sweep_ratios=(0.2, 0.5, 1.0),
        seeds=(0, 1),
        workers=1,
    )


CONFIGS: dict[str, BenchConfig] = {"default": BenchConfig(), "smoke": _smoke()}


def get_config(name: str) -> BenchConfig:
    """A named configuration: ``default`` or ``smoke``."""
    if name not in CONFIGS:
        raise ValueError(f"unknown bench config {name!r}; valid: {', '.join(CONFIGS)}")
    return CONFIGS[name]
