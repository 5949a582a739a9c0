"""Stage-centre annotations for the GMM progress prior: file format, loader and writer.

A file (YAML or JSON) lists, for a small subset of episodes, the frames at the centre of
manipulation-critical stages (alignment, grasp, release, ...)::

    format: frameskip-annotations/1
    episodes:
      - episode_index: 3
        length: 212              # frames in the episode; progress = frame / (length - 1)
        stages:
          - {frame: 61, label: grasp}
          - {frame: 150, label: release}
          - 180                  # a bare frame index is a stage without a label

Only the normalised progress values ``frame / (length - 1)`` reach the prior; the policy
never sees annotations.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from frameskip.cues.tpi import GMMPrior, fit_gmm_prior
from frameskip.fileio import write_text_atomic
from frameskip.validation import check_actions, check_gripper_dims, is_int

FORMAT = "frameskip-annotations/1"


@dataclass(frozen=True)
class Stage:
    frame: int
    label: str | None = None


@dataclass(frozen=True)
class EpisodeAnnotation:
    episode_index: int
    length: int
    stages: tuple[Stage, ...]

    def progress(self) -> np.ndarray:
        """Normalised progress of each stage centre in [0, 1]: (S,)."""
        frames = np.array([s.frame for s in self.stages], dtype=np.float64)
        return frames / max(self.length - 1, 1)


@dataclass(frozen=True)
class Annotations:
    episodes: tuple[EpisodeAnnotation, ...]

    def progress_values(self) -> np.ndarray:
        """All stage-centre progress values, episodes in file order: (total stages,)."""
        if not self.episodes:
            return np.zeros(0)
        return np.concatenate([e.progress() for e in self.episodes])

    def fit_prior(self, n_components: int = 3, seed: int = 0) -> GMMPrior:
        return fit_gmm_prior(self.progress_values(), n_components=n_components, seed=seed)

    def check_lengths(self, lengths: Mapping[int, int], source: str = "the dataset") -> None:
        """Raise ValueError if an annotated episode is missing from, or has another length in,
        ``lengths`` (episode index -> T)."""
        for ep in self.episodes:
            if ep.episode_index not in lengths:
                raise ValueError(f"annotated episode {ep.episode_index} is not in {source}")
            if lengths[ep.episode_index] != ep.length:
                raise ValueError(
                    f"annotated episode {ep.episode_index} has length {ep.length} in the "
                    f"annotations but {lengths[ep.episode_index]} in {source}"
                )

    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "episodes": [
                {
                    "episode_index": e.episode_index,
                    "length": e.length,
                    "stages": [
                        {"frame": s.frame, **({"label": s.label} if s.label else {})}
                        for s in e.stages
                    ],
                }
                for e in self.episodes
            ],
        }

    def save(self, path: str | Path) -> Path:
        """Write YAML (``.yaml``/``.yml``) or JSON atomically (temporary file, then rename)."""
        path = Path(path)
        data = self.to_dict()
        if path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            text = yaml.safe_dump(data, sort_keys=False)
        else:
            text = json.dumps(data, indent=2) + "\n"
        write_text_atomic(path, text)
        return path


def load_annotations(path: str | Path) -> Annotations:
    """Read and validate an annotation file; errors name the file and the episode."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"annotation file {path} does not exist")
    text = path.read_text()
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except Exception as err:  # noqa: BLE001 - any parse error becomes a clear message
        raise ValueError(f"{path}: cannot parse annotations: {err}") from None
    try:
        return parse_annotations(data)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


def parse_annotations(data) -> Annotations:
    """Validate the parsed content of an annotation file (see the module docstring)."""
    if not isinstance(data, Mapping) or "episodes" not in data:
        raise ValueError("expected a mapping with an 'episodes' list")
    fmt = data.get("format", FORMAT)
    if fmt != FORMAT:
        raise ValueError(f"unsupported annotation format {fmt!r}; expected {FORMAT!r}")
    if not isinstance(data["episodes"], list):
        raise ValueError("'episodes' must be a list")
    episodes, seen = [], set()
    for pos, item in enumerate(data["episodes"]):
        episodes.append(_parse_episode(item, pos))
        if episodes[-1].episode_index in seen:
            raise ValueError(f"episode {episodes[-1].episode_index} is annotated twice")
        seen.add(episodes[-1].episode_index)
    return Annotations(tuple(episodes))


def _parse_episode(item, pos: int) -> EpisodeAnnotation:
    where = f"episodes[{pos}]"
    if not isinstance(item, Mapping):
        raise ValueError(f"{where} must be a mapping with episode_index, length, stages")
    missing = [k for k in ("episode_index", "length", "stages") if k not in item]
    if missing:
        raise ValueError(f"{where} lacks {', '.join(missing)}")
    ep, length = item["episode_index"], item["length"]
    if not is_int(ep) or ep < 0:
        raise ValueError(f"{where}: episode_index must be a non-negative integer, got {ep!r}")
    where = f"episode {ep}"
    if not is_int(length) or length < 1:
        raise ValueError(f"{where}: length must be a positive integer, got {length!r}")
    if not isinstance(item["stages"], list) or not item["stages"]:
        raise ValueError(f"{where}: stages must be a non-empty list")
    stages = []
    for raw in item["stages"]:
        if isinstance(raw, Mapping):
            frame, label = raw.get("frame"), raw.get("label")
        else:
            frame, label = raw, None
        if not is_int(frame) or not 0 <= frame < length:
            raise ValueError(f"{where}: stage frame {frame!r} is not an integer in [0, {length})")
        if label is not None and not isinstance(label, str):
            raise ValueError(f"{where}: stage label {label!r} is not a string")
        stages.append(Stage(int(frame), label))
    return EpisodeAnnotation(int(ep), int(length), tuple(stages))


def make_annotations(
    items: Iterable[tuple[int, int, Iterable[tuple[int, str | None]]]],
) -> Annotations:
    """Build from ``(episode_index, length, [(frame, label), ...])`` tuples (validated)."""
    return parse_annotations(
        {
            "episodes": [
                {
                    "episode_index": ep,
                    "length": length,
                    "stages": [{"frame": f, "label": lab} for f, lab in stages],
                }
                for ep, length, stages in items
            ]
        }
    )


def propose_from_gripper(
    actions_per_episode: Iterable[tuple[int, np.ndarray]],
    gripper_dims: Iterable[int],
    *,
    tol: float = 0.05,
) -> tuple[Annotations, list[int]]:
    """Propose stage centres at gripper transitions, for a person to review or use as is.

    Each run of consecutive transition frames (a declared gripper dimension moving by more
    than ``tol`` of its range) is one event, placed at the run's middle frame. Events
    alternate ``grasp`` / ``release``, starting with ``grasp`` (demonstrations start with
    the gripper open). Returns the annotations and the ids of episodes with no transition
    (left out).
    """
    from frameskip.cues.gripper import gripper_transitions
    from frameskip.segments import Segments

    items, skipped = [], []
    for episode, actions in actions_per_episode:
        actions = check_actions(actions, where=f"episode {episode}")
        dims = check_gripper_dims(list(gripper_dims), actions.shape[1])
        if dims is None:
            raise ValueError("proposing stages needs at least one gripper dimension")
        seg = Segments.from_lengths([actions.shape[0]], [episode])
        moving = gripper_transitions(actions, seg, dims, tol)
        frames = np.flatnonzero(moving)
        if frames.size == 0:
            skipped.append(int(episode))
            continue
        runs = np.split(frames, np.flatnonzero(np.diff(frames) > 1) + 1)
        stages = [
            (int(run[len(run) // 2]), "grasp" if i % 2 == 0 else "release")
            for i, run in enumerate(runs)
        ]
        items.append((int(episode), int(actions.shape[0]), stages))
    return make_annotations(items), skipped
