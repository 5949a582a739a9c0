"""Typed, validated configuration for scoring and pruning, with presets and a stable hash.

A :class:`FrameSkipConfig` holds two parts that both change results:

- :class:`ImportanceConfig`: which cues enter the score and their constants;
- :class:`PruningConfig`: how frames are selected from the scores.

Training-schedule settings (warmup, 5:1 anchors) live elsewhere and never enter
:meth:`FrameSkipConfig.hash`, so a cache stays valid across schedules.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from frameskip.cues.tpi import PRIORS
from frameskip.idle import IDLE_SIGNALS
from frameskip.selection import SELECTIONS
from frameskip.validation import check_choice, check_int, check_number

# Bumped whenever a formula changes, so caches built by older scoring code are refused.
SCORING_VERSION = 1

ACTION_SCALINGS = ("none", "std", "range")


@dataclass(frozen=True)
class ImportanceConfig:
    """Per-frame importance: ``I = alpha*AVI^ + beta*VAC^ + gamma*TPI^``, then the gripper factor.

    Cues switched off (``use_* = False``) drop their term; weights are not renormalised.
    """

    use_avi: bool = True
    use_vac: bool = True
    use_tpi: bool = True
    alpha: float = 0.6
    beta: float = 0.2
    gamma: float = 0.2
    avi_window: int = 3
    """k: number of frames after t in AVI's look-ahead variance."""
    avi_lambda: float = 0.1
    action_scaling: str = "none"
    """Per-dimension action scaling before any action difference: none | std | range."""
    action_filter: int = 1
    """Width (odd, frames) of a running median applied to the actions, per trajectory,
    before AVI and the action change of the forced set are computed; 1 (the paper's method)
    applies none. A width of 7 discounts brief out-and-back excursions (operator jitter)
    that the raw action change reads as informative, while gripper transitions (taken from
    the raw actions) and lasting changes of motion stay (preset ``robust``)."""
    vac_max_frames: int = 16
    """At most this many evenly spaced frames (first and last included) per trajectory."""
    vac_clip_percentile: float = 95.0
    vac_eps: float = 1e-6
    tpi_prior: str = "gaussian"
    """gaussian (no annotations) or gmm (fitted to annotated stage centres)."""
    tpi_sigma2: float = 0.2
    gmm_components: int = 3
    gmm_seed: int = 0
    gripper_factor: bool = True
    """Multiply the score by ``1 + gripper_boost * g(t)`` (see ``cues.gripper``)."""
    gripper_boost: float = 1.0
    gripper_floor: float = 0.05
    """Added to the base score before the factor, so a zero score can still be boosted."""
    gripper_transition_tol: float = 0.05
    """A gripper dim 'changes' at t when |delta| exceeds this fraction of its range."""

    def validate(self) -> None:
        check_choice("importance.action_scaling", self.action_scaling, ACTION_SCALINGS)
        PRIORS.check(self.tpi_prior)
        for name in ("alpha", "beta", "gamma", "avi_lambda", "gripper_boost", "gripper_floor"):
            check_number(f"importance.{name}", getattr(self, name), lo=0.0)
        check_int("importance.avi_window", self.avi_window, lo=1)
        check_int("importance.action_filter", self.action_filter, lo=1)
        if self.action_filter % 2 == 0:
            raise ValueError(
                f"importance.action_filter must be an odd number of frames, got "
                f"{self.action_filter}"
            )
        check_int("importance.vac_max_frames", self.vac_max_frames, lo=2)
        check_int("importance.gmm_components", self.gmm_components, lo=1)
        check_int("importance.gmm_seed", self.gmm_seed, lo=0)
        check_number("importance.vac_clip_percentile", self.vac_clip_percentile, 0.0, 100.0)
        check_number("importance.vac_eps", self.vac_eps, lo=0.0, lo_open=True)
        check_number("importance.tpi_sigma2", self.tpi_sigma2, lo=0.0, lo_open=True)
        check_number("importance.gripper_transition_tol", self.gripper_transition_tol, 0.0, 1.0)
        if not (self.use_avi or self.use_vac or self.use_tpi):
            raise ValueError("importance: at least one of use_avi, use_vac, use_tpi must be true")


@dataclass(frozen=True)
class PruningConfig:
    """Ratio-aware selection of retained frames (method §2)."""

    selection: str = "importance"
    """importance (quantile + count repair) or random (uniform subset, seeded per episode)."""
    k_min: int = 5
    preserve_transitions: bool = True
    """Force-keep frame 0, frame T-1, gripper transitions and the top action-change decile."""
    action_change_fraction: float = 0.1
    """Share of frames (ceil) with the largest non-zero action change that are forced."""
    max_gap: int | None = None
    """If set, fill gaps between consecutive retained frames longer than this (in frames)."""
    seed: int = 0
    """Seed of the random selection (combined with the episode index)."""
    idle_signal: str = "change"
    """The ``idle`` selection's motion signal (:mod:`frameskip.idle`): ``change`` for
    absolute-position actions, ``magnitude`` for delta or velocity actions."""
    idle_threshold: float = 0.05
    """A frame is near-static when its motion is at most this fraction of its trajectory's
    95th-percentile motion (and it lies in a run of ``idle_min_run`` such frames)."""
    idle_min_run: int = 5
    """Shortest run of still frames (frames) that counts as idle."""

    def validate(self) -> None:
        SELECTIONS.check(self.selection)
        check_choice("pruning.idle_signal", self.idle_signal, IDLE_SIGNALS)
        check_number("pruning.idle_threshold", self.idle_threshold, 0.0, 1.0)
        if self.idle_threshold >= 1.0:
            raise ValueError(f"pruning.idle_threshold must be < 1, got {self.idle_threshold}")
        check_int("pruning.idle_min_run", self.idle_min_run, lo=1)
        check_int("pruning.k_min", self.k_min, lo=1)
        check_number("pruning.action_change_fraction", self.action_change_fraction, 0.0, 1.0)
        if self.max_gap is not None:
            check_int("pruning.max_gap", self.max_gap, lo=1)
        check_int("pruning.seed", self.seed, lo=0)


@dataclass(frozen=True)
class FrameSkipConfig:
    """Everything that changes which frames are kept. Build with :func:`preset` or :meth:`load`."""

    preset: str = "full"
    importance: ImportanceConfig = field(default_factory=ImportanceConfig)
    pruning: PruningConfig = field(default_factory=PruningConfig)

    def __post_init__(self) -> None:
        self.importance.validate()
        self.pruning.validate()

    # -- serialisation -------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FrameSkipConfig:
        """Build from ``{"preset": ..., "importance": {...}, "pruning": {...}}``.

        The preset (default ``full``) is applied first, then the given fields override it.
        Unknown keys raise ``ValueError`` listing the valid ones.
        """
        if not isinstance(data, Mapping):
            raise ValueError(f"config must be a mapping, got {type(data).__name__}")
        _check_keys("config", data, ("preset", "importance", "pruning"))
        base = preset(data.get("preset", "full"))
        importance = _override(base.importance, data.get("importance") or {}, "importance")
        pruning = _override(base.pruning, data.get("pruning") or {}, "pruning")
        return cls(preset=base.preset, importance=importance, pruning=pruning)

    @classmethod
    def load(cls, path: str | Path) -> FrameSkipConfig:
        """Load a YAML (``.yaml``/``.yml``) or JSON file."""
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix not in (".yaml", ".yml", ".json"):
            raise ValueError(f"{path}: config files must end in .yaml, .yml or .json")
        text = path.read_text(encoding="utf-8")
        import yaml

        try:
            data = json.loads(text) if suffix == ".json" else (yaml.safe_load(text) or {})
        except (json.JSONDecodeError, yaml.YAMLError) as err:
            raise ValueError(
                f"{path}: cannot parse the configuration: {_parse_error(err)}"
            ) from None
        try:
            return cls.from_dict(data)
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from None

    def hash_fields(self) -> dict[str, Any]:
        """The fields that change results (importance, pruning, scoring version)."""
        importance = dataclasses.asdict(self.importance)
        if importance["action_filter"] == 1:  # off: hashes as before the option existed
            del importance["action_filter"]
        pruning = dataclasses.asdict(self.pruning)
        if self.pruning.selection != "idle":  # unused: hashes as before the options existed
            for name in ("idle_signal", "idle_threshold", "idle_min_run"):
                del pruning[name]
        return {
            "scoring_version": SCORING_VERSION,
            "importance": importance,
            "pruning": pruning,
        }

    def hash(self) -> str:
        """Stable hex digest over :meth:`hash_fields` (the preset *name* is not hashed)."""
        blob = json.dumps(self.hash_fields(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def replace(self, **changes: Any) -> FrameSkipConfig:
        return replace(self, **changes)


# -- presets --------------------------------------------------------------------------------------

_NO_PRESERVE = PruningConfig(preserve_transitions=False)
_PRESETS: dict[str, tuple[ImportanceConfig, PruningConfig]] = {
    "random": (
        ImportanceConfig(use_vac=False, use_tpi=False, gripper_factor=False),
        PruningConfig(selection="random", preserve_transitions=False),
    ),
    "avi": (ImportanceConfig(use_vac=False, use_tpi=False, gripper_factor=False), _NO_PRESERVE),
    "avi+tpi": (ImportanceConfig(use_vac=False, gripper_factor=False), _NO_PRESERVE),
    "avi+vac": (ImportanceConfig(use_tpi=False, gripper_factor=False), _NO_PRESERVE),
    "avi+vac+tpi": (ImportanceConfig(gripper_factor=False), _NO_PRESERVE),
    "full": (ImportanceConfig(), PruningConfig()),
    "robust": (ImportanceConfig(action_filter=7), PruningConfig()),
    "coverage": (
        ImportanceConfig(),
        PruningConfig(selection="coverage", action_change_fraction=0.0),
    ),
    "idle-trim": (
        ImportanceConfig(use_vac=False, use_tpi=False, gripper_factor=False),
        PruningConfig(selection="idle", preserve_transitions=False, k_min=1),
    ),
}
PRESETS: tuple[str, ...] = tuple(_PRESETS)


def preset(name: str) -> FrameSkipConfig:
    """Configuration of an ablation variant: random, avi, avi+tpi, avi+vac, avi+vac+tpi, full,
    and three presets not in the paper:

    - ``robust``: ``full`` with AVI and the forced set's action change computed on
      median-filtered actions (``importance.action_filter: 7``);
    - ``coverage``: ``full``'s importance kept *within* an even coverage of each trajectory
      (``pruning.selection: coverage``; forced: first, last frame and gripper transitions);
    - ``idle-trim``: every frame that is not near-static, whatever ratio that gives
      (``pruning.selection: idle``, :mod:`frameskip.idle`); the cheap baseline.
    """
    check_choice("preset", name, PRESETS)
    importance, pruning = _PRESETS[name]
    return FrameSkipConfig(preset=name, importance=importance, pruning=pruning)


def resolve_config(config: FrameSkipConfig | str | Mapping[str, Any] | None) -> FrameSkipConfig:
    """Accept a config, a preset name, a mapping or None (the default ``full`` preset)."""
    if config is None:
        return FrameSkipConfig()
    if isinstance(config, FrameSkipConfig):
        return config
    if isinstance(config, str):
        return preset(config)
    return FrameSkipConfig.from_dict(config)


def _parse_error(err: Exception) -> str:
    """A one-line description of a JSON / YAML parse error, with its line and column."""
    mark = getattr(err, "problem_mark", None)
    if mark is not None:  # yaml.MarkedYAMLError
        problem = getattr(err, "problem", None) or err
        return f"{problem} (line {mark.line + 1}, column {mark.column + 1})"
    return str(err)


# -- validation helpers ---------------------------------------------------------------------------


def _override(obj: Any, values: Mapping[str, Any], section: str) -> Any:
    if not isinstance(values, Mapping):
        raise ValueError(f"{section} must be a mapping, got {type(values).__name__}")
    _check_keys(section, values, tuple(f.name for f in fields(obj)))
    return replace(obj, **values)


def _check_keys(section: str, data: Mapping[str, Any], valid: tuple[str, ...]) -> None:
    unknown = sorted(set(data) - set(valid))
    if unknown:
        raise ValueError(
            f"unknown {section} key(s) {', '.join(map(repr, unknown))}; valid: {', '.join(valid)}"
        )
