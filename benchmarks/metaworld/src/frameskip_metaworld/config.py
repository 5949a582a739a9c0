"""Configurations of the Meta-World harness: what is collected, trained, evaluated and run.

Named configurations: ``default`` (the first published run, 6 scripted demonstrations per
task), ``smoke`` (one task, a few hundred steps, a few episodes; checks the pipeline end to
end in CI, not the result), and the regime study of docs/results.md: ``rich`` (D1,
teleoperation-like data, 4 tasks x 200 demonstrations, full-frame training sees < 2 epochs),
``limited`` (D2, the same arms and steps on 6 demonstrations per task) and ``image`` (D3,
D1 with the image-conditioned policy). Every field can be overridden from the command line
or :meth:`BenchConfig.replace`.

A variant is a library preset plus optional config overrides joined by ``+``
(:func:`parse_variant`): ``full+gap8`` is preset ``full`` with ``pruning.max_gap: 8``,
``full+kmin10`` sets ``pruning.k_min: 10``, and ``avi+tpi+pruning.k_min=3`` any field.

A run is one (variant, retention ratio, warmup, optimiser steps, training seed) cell; its
identity (:meth:`RunSpec.key`) plus the digests of the training and evaluation settings
decide whether a stored result can be reused.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
from dataclasses import dataclass, field
from typing import Any

import yaml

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

STUDY_VARIANTS: tuple[str, ...] = (FULL_FRAME, "random", "avi+tpi", "full", "full+gap8")
"""The regime study's arms: full-frame, random, ``avi+tpi``, ``full``, ``full`` with gap
filling (no gap longer than 8 frames)."""

ORACLE = "oracle"
"""The positive control: frames within ``ORACLE_WINDOW`` of the simulator's recorded grasp,
release and success events (closest first), the rest of each episode's K_r drawn uniformly
at random (seeded by the training seed); not a library preset, it needs the simulator."""
ORACLE_WINDOW = 4
"""Half-width (frames) of the oracle's windows around each event."""

CONVERGED_VARIANTS: tuple[str, ...] = (FULL_FRAME, "full", "random", ORACLE, "robust")
"""The converged study's arms: full-frame, the paper's method, random, the oracle (positive
control) and the ``robust`` preset (median-filtered action change, not in the paper)."""

_SHORTHANDS = {"gap": ("pruning", "max_gap"), "kmin": ("pruning", "k_min")}


def parse_variant(name: str) -> tuple[str, dict]:
    """``(preset, overrides)`` of a variant name (see the module docstring).

    ``full-frame`` is ``("full", {})`` (trained at ratio 1.0 only). Overrides are a
    ``{"importance": {...}, "pruning": {...}}`` mapping for ``FrameSkipConfig.from_dict``.
    Raises ValueError naming the token that is neither a preset, a shorthand (``gap<N>``,
    ``kmin<N>``) nor ``section.field=value``.
    """
    from frameskip.config import PRESETS, FrameSkipConfig

    if name == FULL_FRAME:
        return "full", {}
    if name == ORACLE:
        return "random", {}  # scored as random; the ranking comes from the events
    presets = sorted(PRESETS, key=len, reverse=True)
    base = next((p for p in presets if name == p or name.startswith(p + "+")), None)
    if base is None:
        raise ValueError(
            f"variant {name!r} must start with a preset ({', '.join(PRESETS)}) or be {FULL_FRAME!r}"
        )
    overrides: dict[str, dict] = {}
    for token in filter(None, name[len(base) :].split("+")):
        match = re.fullmatch(r"([a-z]+)(\d+)", token)
        if match and match.group(1) in _SHORTHANDS:
            section, key = _SHORTHANDS[match.group(1)]
            value: Any = int(match.group(2))
        elif "=" in token and "." in token.split("=", 1)[0]:
            path, raw = token.split("=", 1)
            section, key = path.split(".", 1)
            value = yaml.safe_load(raw)
        else:
            raise ValueError(
                f"variant {name!r}: cannot read {token!r}; use gap<N>, kmin<N> or "
                "section.field=value (e.g. full+pruning.max_gap=8)"
            )
        overrides.setdefault(section, {})[key] = value
    FrameSkipConfig.from_dict({"preset": base, **overrides})  # unknown keys / values raise
    return base, overrides


def variant_slug(name: str) -> str:
    """A file-name-safe form of a variant name (``full+gap8`` -> ``full_gap8``)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name.replace("+", "_").replace("=", "-"))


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
        slow_rate: expected slow segments per demonstration-second (80 steps; seeded): for
            ``slow_len`` steps the expert's xyz command is scaled by a factor drawn from
            ``slow_speed`` (a hesitant, slower approach), recorded as executed.
        slow_len: (min, max) steps of one slow segment.
        slow_speed: (min, max) speed factor of a slow segment.
        jitter_rate: expected small corrective jitters per 80 steps (seeded): for
            ``jitter_len`` steps the hand moves ``jitter_scale`` in a random xyz direction
            for the first half and back for the second, the gripper held, then the expert
            takes over again.
        jitter_len: (min, max) steps of one jitter (even lengths return to the start).
        jitter_scale: xyz command magnitude of a jitter.
        video: record the camera (rendering every kept demonstration); the runner turns it
            off when no arm needs images (no VAC from video, state-only policy).
        image_size: square camera resolution in pixels (64-128).
        camera: Meta-World camera; ``corner2`` rendered upright (both axes flipped).
        fps: dataset frame rate (Meta-World steps at 80 Hz: 5 MuJoCo steps of 2.5 ms).
        annotate_fraction: share of episodes (at least one) whose stage events are written
            as stage annotations for the GMM progress prior.
        idle_head: (min, max) steps the operator waits before starting (zero xyz, the
            gripper command held at its initial value); (0, 0) records none.
        idle_hold: (min, max) steps the hand holds still after the release tail (zero
            xyz, the gripper open) before the recording stops; (0, 0) records none.
    """

    tasks: tuple[str, ...] = DEFAULT_TASKS
    demos_per_task: int = 6
    seed: int = 0
    noise: float = 0.2
    max_steps: int = 200
    tail: int = 10
    pause_rate: float = 0.0
    pause_len: tuple[int, int] = (5, 15)
    slow_rate: float = 0.0
    slow_len: tuple[int, int] = (10, 30)
    slow_speed: tuple[float, float] = (0.25, 0.5)
    jitter_rate: float = 0.0
    jitter_len: tuple[int, int] = (2, 6)
    jitter_scale: float = 0.3
    video: bool = True
    image_size: int = 64
    camera: str = "corner2"
    fps: int = 80
    annotate_fraction: float = 0.05
    idle_head: tuple[int, int] = (0, 0)
    idle_hold: tuple[int, int] = (0, 0)

    def key(self) -> dict:
        """The settings that identify a collection; the idle head and hold only when set,
        so collections made before they existed keep their identity."""
        data = dataclasses.asdict(self)
        for name in ("idle_head", "idle_hold"):
            if tuple(data[name]) == (0, 0):
                del data[name]
        return data

    def validate(self) -> None:
        if not self.tasks:
            raise ValueError("collect.tasks must name at least one Meta-World task")
        if self.demos_per_task < 1:
            raise ValueError("collect.demos_per_task must be >= 1")
        if not 16 <= self.image_size <= 256:
            raise ValueError("collect.image_size must be in [16, 256] pixels")
        rates = (self.noise, self.pause_rate, self.slow_rate, self.jitter_rate, self.tail)
        if min(rates) < 0:
            raise ValueError("collect.noise, pause_rate, slow_rate, jitter_rate, tail must be >= 0")
        for name, least in (("pause_len", 1), ("slow_len", 1), ("jitter_len", 1)) + (
            ("idle_head", 0),
            ("idle_hold", 0),
        ):
            lo, hi = getattr(self, name)
            if not least <= lo <= hi:
                raise ValueError(f"collect.{name} must be (min, max) with {least} <= min <= max")
        lo, hi = self.slow_speed
        if not 0 < lo <= hi <= 1:
            raise ValueError("collect.slow_speed must be (min, max) with 0 < min <= max <= 1")
        if not 0 < self.jitter_scale <= 1:
            raise ValueError("collect.jitter_scale must be in (0, 1]")
        if self.max_steps < 1:
            raise ValueError("collect.max_steps must be >= 1")
        if not 0 < self.annotate_fraction <= 1:
            raise ValueError("collect.annotate_fraction must be in (0, 1]")

    @property
    def regime(self) -> str:
        """``scripted``, ``teleop-like`` (pauses, slow segments or jitters) or
        ``idle-heavy`` (teleoperation-like with an idle head or hold)."""
        if max(self.idle_head) > 0 or max(self.idle_hold) > 0:
            return "idle-heavy"
        teleop = self.pause_rate > 0 or self.slow_rate > 0 or self.jitter_rate > 0
        return "teleop-like" if teleop else "scripted"

    @property
    def max_attempts(self) -> int:
        """Attempts per task before collection gives up (failed ones are skipped)."""
        return 20 * self.demos_per_task + 20

    @property
    def seed_range(self) -> range:
        """Every variant seed a demonstration attempt may use (per task)."""
        return range(self.seed, self.seed + self.max_attempts + 1)


@dataclass(frozen=True)
class TrainSpec:
    """The policy and its optimiser (the step budget is per run, see :class:`RunSpec`).

    Attributes:
        batch_size: frames per mini-batch (every variant, every step).
        lr: AdamW peak learning rate.
        lr_schedule: ``cosine`` (decay to 10% over the run's steps) or ``constant`` (after
            ``lr_warmup`` linear warmup steps), which makes a checkpoint's policy the same
            as a run stopped there (success-versus-steps curves from one run).
        lr_warmup: linear learning-rate warmup steps (``constant`` schedule).
        policy: ``state`` (state + task) or ``image`` (a small CNN on the camera image plus
            state + task; needs the video).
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
    lr_schedule: str = "cosine"
    lr_warmup: int = 0
    policy: str = "state"
    weight_decay: float = 1e-4
    hidden: int = 256
    layers: int = 3
    task_dim: int = 32
    chunk: int = 8
    flow_steps: int = 10
    grad_clip: float = 1.0

    def validate(self) -> None:
        if self.lr_schedule not in ("cosine", "constant"):
            raise ValueError(
                f"train.lr_schedule must be cosine or constant, got {self.lr_schedule!r}"
            )
        if self.policy not in ("state", "image"):
            raise ValueError(f"train.policy must be state or image, got {self.policy!r}")
        if self.batch_size < 1 or self.lr <= 0 or self.lr_warmup < 0:
            raise ValueError("train.batch_size must be >= 1, lr > 0 and lr_warmup >= 0")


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
        parse_variant(self.variant)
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
        name = variant_slug(self.variant)
        return f"{name}-r{self.ratio:g}-w{self.warmup}-s{self.steps}-seed{self.seed}"

    def key(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class BenchConfig:
    """A full harness configuration (see the module docstring).

    Attributes:
        variants: Table 5's rows (at ``pruned_ratio``): presets, optionally with overrides
            (:func:`parse_variant`).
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
        collect_workers: processes that simulate (and render) demonstrations in parallel
            (the dataset does not depend on it).
        checkpoints: evaluations per run, evenly spaced, the last at the budget: one run
            gives a success-versus-steps curve (use ``train.lr_schedule="constant"``).
        cache_ratios: ratios every cache holds.
        warmup: a full-frame warmup of this many steps at every budget (overrides
            ``warmup_fraction``): a longer budget then continues the shorter one's runs step
            for step (constant learning rate, same seeds), which is how a study is extended.
        first_checkpoint: evaluate only at checkpoints from this step on (the final one
            always), e.g. when the earlier ones are those of the shorter runs.
        reading: apply the pre-registered reading of the converged study
            (:func:`frameskip_metaworld.tables.preregistered_reading`) to the curves;
            it does not change any run.
        arms: further ``(variant, ratio)`` cells run at every budget and seed beside
            ``variants`` at ``pruned_ratio`` (the success-retention curve of the trade-off
            study); each ratio must be in ``cache_ratios``.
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
    collect_workers: int = 1
    checkpoints: int = 1
    cache_ratios: tuple[float, ...] = (0.1, 0.2, 0.3, 0.5, 1.0)
    warmup: int | None = None
    first_checkpoint: int = 0
    reading: bool = False
    arms: tuple[tuple[str, float], ...] = ()

    def _check_schedule(self) -> None:
        """Counts >= 1, the pruned ratio in (0, 1), a non-empty pruned : full pattern."""
        if self.checkpoints < 1 or self.workers < 1 or self.collect_workers < 1:
            raise ValueError("checkpoints, workers and collect_workers must be >= 1")
        if not 0 < self.pruned_ratio < 1:
            raise ValueError(f"pruned_ratio must be in (0, 1), got {self.pruned_ratio}")
        if self.pruned_batches < 0 or self.full_batches < 0:
            raise ValueError("pruned_batches and full_batches must be >= 0")
        if self.pruned_batches + self.full_batches == 0:
            raise ValueError("pruned_batches + full_batches must be >= 1")

    def __post_init__(self) -> None:
        self.collect.validate()
        self.train.validate()
        for v in self.variants:
            parse_variant(v)
        if self.sweep_variant == FULL_FRAME:
            raise ValueError("sweep_variant must be a preset, not full-frame")
        parse_variant(self.sweep_variant)
        self._check_schedule()
        demo_seeds = self.collect.seed_range
        lo, hi = self.eval.seed, self.eval.seed + self.eval.episodes
        if lo < demo_seeds.stop and demo_seeds.start < hi:
            raise ValueError(
                f"evaluation seeds {lo}..{hi - 1} overlap the demonstration seeds "
                f"{demo_seeds.start}..{demo_seeds.stop - 1} (up to {self.collect.max_attempts} "
                f"attempts per task): set eval.seed >= {demo_seeds.stop} or collect.seed "
                f">= {hi}"
            )
        if self.train.policy == "image" and not self.collect.video:
            raise ValueError("the image policy needs the video: collect.video must be true")
        if self.tpi_prior not in ("gmm", "gaussian"):
            raise ValueError("tpi_prior must be 'gmm' or 'gaussian'")
        if not self.seeds or not self.budgets:
            raise ValueError("at least one seed and one budget are needed")
        if not 0 <= self.warmup_fraction < 1:
            raise ValueError("warmup_fraction must be in [0, 1)")
        if self.warmup is not None and not 0 <= self.warmup < min(self.budgets):
            raise ValueError(
                f"warmup must be in [0, {min(self.budgets)}) steps (the smallest budget), "
                f"got {self.warmup}"
            )
        if not 0 <= self.first_checkpoint <= min(self.budgets):
            raise ValueError(
                f"first_checkpoint must be in [0, {min(self.budgets)}] (the smallest budget), "
                f"got {self.first_checkpoint}"
            )
        for variant, _ in self.arms:
            parse_variant(variant)
        needed = {self.pruned_ratio, *self.sweep_ratios, *(r for _, r in self.arms)}
        missing = sorted(r for r in needed if r < 1.0 and r not in self.cache_ratios)
        if missing:
            raise ValueError(f"ratios {missing} are trained on but not in cache_ratios")

    # -- the plan ----------------------------------------------------------------------------
    def needs_video(self) -> bool:
        """Whether any arm needs the camera: VAC from video, or the image policy."""
        from frameskip.config import FrameSkipConfig

        if self.train.policy == "image":
            return True
        if self.vac is None or self.vac.startswith("column:"):
            return False
        names = [*self.variants, self.sweep_variant] if self.sweep_ratios else [*self.variants]
        names += [v for v, _ in self.arms]
        for name in names:
            base, over = parse_variant(name)
            if name != FULL_FRAME:
                cfg = FrameSkipConfig.from_dict({"preset": base, **over})
                if cfg.importance.use_vac:
                    return True
        return False

    def collect_spec(self) -> CollectSpec:
        """The collection this configuration trains on: ``collect`` with the camera only
        when an arm needs it."""
        return dataclasses.replace(self.collect, video=self.collect.video and self.needs_video())

    def checkpoint_steps(self, steps: int) -> tuple[int, ...]:
        """Steps at which a run of ``steps`` is evaluated (evenly spaced, the last = steps;
        none before ``first_checkpoint`` but the last)."""
        n = self.checkpoints
        marks = {max(1, math.ceil(steps * (k + 1) / n)) for k in range(n)}
        return tuple(sorted(m for m in marks if m >= self.first_checkpoint or m == steps))

    def warmup_steps(self, steps: int, fraction: float | None = None) -> int:
        """Full-frame warmup of a ``steps`` run: ``warmup`` if set (and no ``fraction`` is
        asked for), else the share ``warmup_fraction`` (or ``fraction``) of the steps."""
        if fraction is None and self.warmup is not None:
            return int(self.warmup)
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
                for variant, ratio in self.arms:
                    add(variant, ratio, steps, seed)
        for steps in self.sweep_budgets:
            for seed in self.seeds_for(steps):
                for ratio in self.sweep_ratios:
                    add(self.sweep_variant, ratio, steps, seed)
                for fraction in self.warmup_sweep:
                    add(self.sweep_variant, self.pruned_ratio, steps, seed, fraction)
        return list(out.values())

    # -- identity ----------------------------------------------------------------------------
    def collect_key(self) -> dict:
        return self.collect_spec().key()

    def result_key(self) -> dict:
        """Settings that change a run's result besides its :class:`RunSpec` and the data."""
        return {
            "train": dataclasses.asdict(self.train),
            "eval": dataclasses.asdict(self.eval),
            "pruned_batches": self.pruned_batches,
            "full_batches": self.full_batches,
            "tpi_prior": self.tpi_prior,
            "vac": self.vac,
            "checkpoints": self.checkpoints,
            # added only when set, so results made before the setting existed stay valid
            **({"first_checkpoint": self.first_checkpoint} if self.first_checkpoint else {}),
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
        variants=(FULL_FRAME, "random", "avi+vac", "full", "full+gap8"),
        budgets=(200,),
        sweep_budgets=(200,),
        sweep_ratios=(0.2, 0.5, 1.0),
        seeds=(0, 1),
        workers=1,
        checkpoints=2,
    )


TELEOP_LIKE = CollectSpec(
    demos_per_task=200,
    noise=0.1,
    pause_rate=1.0,
    slow_rate=1.0,
    jitter_rate=1.5,
    max_steps=250,
)
"""D1's collection: scripted experts made teleoperation-like (pauses, slow segments,
corrective jitters), 200 demonstrations per task."""


def _rich() -> BenchConfig:
    """D1, data-rich: full-frame training sees < 2 epochs of ~100k+ frames."""
    return BenchConfig(
        name="rich",
        collect=TELEOP_LIKE,
        train=TrainSpec(lr_schedule="constant", lr_warmup=100),
        eval=EvalSpec(episodes=10, seed=100_000, horizon=200, horizon_factor=0.0, n_envs=10),
        variants=STUDY_VARIANTS,
        vac=None,
        budgets=(1500,),
        checkpoints=3,
        warmup_fraction=0.1,
        sweep_ratios=(),
        sweep_budgets=(),
        seeds=tuple(range(8)),
        workers=1,
        collect_workers=2,
    )


def _limited() -> BenchConfig:
    """D2, data-limited contrast: D1's arms, steps and evaluation on 6 demonstrations per
    task (the first 6 of D1's seeds, so the same demonstrations D1 starts with)."""
    rich = _rich()
    return rich.replace(name="limited", collect=dataclasses.replace(rich.collect, demos_per_task=6))


def _image() -> BenchConfig:
    """D3: D1 with the image-conditioned policy (the camera is recorded)."""
    rich = _rich()
    return rich.replace(
        name="image",
        collect=dataclasses.replace(rich.collect, video=True),
        train=dataclasses.replace(rich.train, policy="image"),
    )


def _converged() -> BenchConfig:
    """D1 trained to a plateau, powered: 12,000 steps (checkpoints every 3,000), warmup 5%,
    16 paired seeds x 50 evaluation episodes per task, the oracle and ``robust`` arms."""
    rich = _rich()
    return rich.replace(
        name="converged",
        eval=dataclasses.replace(rich.eval, episodes=50),
        variants=CONVERGED_VARIANTS,
        budgets=(12_000,),
        checkpoints=4,
        warmup_fraction=0.05,
        seeds=tuple(range(16)),
        reading=True,
    )


def _converged_long() -> BenchConfig:
    """The converged study extended to 24,000 steps: the same runs continued (warmup kept at
    the 600 steps of the 12,000-step runs, constant learning rate, same seeds, so the first
    12,000 steps are those runs step for step), evaluated every 3,000 steps from 12,000 on
    (12,000 again, as a check that the continuation is the same run)."""
    conv = _converged()
    return conv.replace(
        name="converged-long",
        budgets=(24_000,),
        checkpoints=8,
        warmup=conv.warmup_steps(conv.budgets[0]),
        first_checkpoint=12_000,
    )


IDLE_TRIM = "idle-trim"
"""The cheap baseline: every frame that is not near-static (:mod:`frameskip.idle`). Its view
is the same at every nominal ratio; its runs use the view stored at ``pruned_ratio`` (the
ratio in their run id) and report the achieved ratio."""

TRADEOFF_RATIOS: tuple[float, ...] = (0.05, 0.1)
"""The aggressive ratios of the trade-off study (r = 0.2 comes from the converged study)."""
D1_IDLE_TRIM_RATIO = 0.92
"""``idle-trim``'s achieved ratio on D1 (0.916: 8.4% of D1's frames are near-static, all in
pauses), measured on the collection before the runs; ``random`` runs there as its matched
control."""
D4_IDLE_TRIM_RATIO = 0.27
"""``idle-trim``'s achieved ratio on D4 (0.270: 73.0% of D4's 341,070 frames are
near-static), measured on the collection before the runs; ``random`` runs there as its
matched control."""


def _tradeoff() -> BenchConfig:
    """The success-retention curve on D1 (docs/results.md §11): ``random``, ``full`` and
    ``coverage`` at r = 0.05 and 0.1, ``coverage`` at 0.2, ``idle-trim`` at its own ratio and
    ``random`` at idle-trim's ratio (its matched control), beside the converged study's
    full-frame, ``random`` and ``full`` at 0.2, whose runs it reuses (the same training,
    evaluation and seeds, so the same run digests). 8 paired seeds first."""
    conv = _converged()
    # ``full`` keeps 0.119 of D1 at both 0.05 and 0.1 (its forced set alone exceeds K_r), so
    # the two views are the same frames: it runs at 0.1 only.
    arms = [(v, r) for r in TRADEOFF_RATIOS for v in ("random", "coverage")] + [("full", 0.1)]
    arms += [("coverage", 0.2), (IDLE_TRIM, 0.2), ("random", D1_IDLE_TRIM_RATIO)]
    return conv.replace(
        name="tradeoff",
        variants=(FULL_FRAME, "random", "full"),
        arms=tuple(arms),
        cache_ratios=(0.05, 0.1, 0.2, 0.3, 0.5, D1_IDLE_TRIM_RATIO, 1.0),
        seeds=tuple(range(8)),
        reading=False,
    )


IDLE_HEAVY = dataclasses.replace(
    TELEOP_LIKE,
    pause_rate=1.5,
    pause_len=(20, 80),
    idle_head=(40, 160),
    idle_hold=(80, 200),
)
"""D4's collection: D1's tasks, experts and teleoperation-like segments, made idle the way
real teleoperation is: an idle head before the operator starts (40-160 steps), a hold after
the release (80-200 steps) and longer, more frequent pauses (20-80 steps, 1.5 per 80 steps)."""


def _idle() -> BenchConfig:
    """D4, idle-heavy: full-frame, ``random``, ``full`` and ``coverage`` at r = 0.2,
    ``idle-trim`` at its own ratio and ``random`` at idle-trim's ratio; 12,000 steps as §10,
    evaluation horizon 400 (an idle head of up to 160 steps plus the task), 8 paired seeds."""
    conv = _converged()
    return conv.replace(
        name="idle",
        collect=IDLE_HEAVY,
        eval=dataclasses.replace(conv.eval, horizon=400),
        variants=(FULL_FRAME, "random", "full", "coverage", IDLE_TRIM),
        arms=(("random", D4_IDLE_TRIM_RATIO),),
        cache_ratios=(0.1, 0.2, D4_IDLE_TRIM_RATIO, 1.0),
        seeds=tuple(range(8)),
        reading=False,
    )


CONFIGS: dict[str, BenchConfig] = {
    "default": BenchConfig(),
    "smoke": _smoke(),
    "rich": _rich(),
    "limited": _limited(),
    "image": _image(),
    "converged": _converged(),
    "converged-long": _converged_long(),
    "tradeoff": _tradeoff(),
    "idle": _idle(),
}


def get_config(name: str) -> BenchConfig:
    """A named configuration (``default``, ``smoke``, ``rich``, ``limited``, ``image``,
    ``converged``, ``converged-long``)."""
    if name not in CONFIGS:
        raise ValueError(f"unknown bench config {name!r}; valid: {', '.join(CONFIGS)}")
    return CONFIGS[name]
