import numpy as np
import pytest

import frameskip
from frameskip.annotations import FORMAT, load_annotations, make_annotations, parse_annotations

EXAMPLE = """
format: frameskip-annotations/1
episodes:
  - episode_index: 3
    length: 101
    stages:
      - {frame: 20, label: grasp}
      - {frame: 80, label: release}
  - episode_index: 9
    length: 51
    stages: [10, {frame: 25, label: grasp}, 50]
"""


def test_load_yaml_and_progress(tmp_path):
    path = tmp_path / "a.yaml"
    path.write_text(EXAMPLE)
    ann = load_annotations(path)
    assert [e.episode_index for e in ann.episodes] == [3, 9]
    assert ann.episodes[1].stages[0].label is None
    np.testing.assert_allclose(ann.progress_values(), [0.2, 0.8, 0.2, 0.5, 1.0])


def test_round_trip_json_and_yaml(tmp_path):
    ann = make_annotations([(0, 11, [(2, "grasp"), (8, "release")]), (5, 3, [(1, None)])])
    for name in ("a.json", "a.yaml"):
        ann.save(tmp_path / name)
        assert load_annotations(tmp_path / name) == ann
    assert ann.to_dict()["format"] == FORMAT


def test_fit_prior_from_annotations_feeds_gmm_tpi():
    rng = np.random.default_rng(0)
    items = []
    for ep in range(30):
        length = int(rng.integers(80, 200))
        stages = [
            (int(c * (length - 1)), lab)
            for c, lab in ((0.3, "grasp"), (0.7, "release"), (0.95, "done"))
        ]
        items.append((ep, length, stages))
    prior = make_annotations(items).fit_prior(3, seed=0)
    np.testing.assert_allclose(prior.means, [0.3, 0.7, 0.95], atol=0.02)
    cfg = frameskip.FrameSkipConfig.from_dict({"importance": {"tpi_prior": "gmm"}})
    s = frameskip.score_trajectory(np.zeros((101, 2)), tpi_prior=prior, config=cfg)
    # One TPI peak per annotated stage (progress 0.3, 0.7, 0.95 of 101 frames).
    peaks = [t for t in range(1, 100) if s.tpi[t - 1] < s.tpi[t] >= s.tpi[t + 1]]
    assert len(peaks) == 3
    np.testing.assert_allclose(peaks, [30, 70, 95], atol=2)


@pytest.mark.parametrize(
    "data, message",
    [
        ([], "mapping with an 'episodes' list"),
        ({"format": "other/2", "episodes": []}, "unsupported annotation format"),
        ({"episodes": [{"episode_index": 1, "length": 10}]}, r"episodes\[0\] lacks stages"),
        (
            {"episodes": [{"episode_index": 1, "length": 10, "stages": [10]}]},
            r"episode 1: stage frame 10 is not an integer in \[0, 10\)",
        ),
        (
            {"episodes": [{"episode_index": 1, "length": 0, "stages": [0]}]},
            "episode 1: length must be a positive",
        ),
        (
            {"episodes": [{"episode_index": -2, "length": 5, "stages": [0]}]},
            "episode_index must be a non-negative",
        ),
        (
            {"episodes": [{"episode_index": 1, "length": 5, "stages": []}]},
            "stages must be a non-empty list",
        ),
        (
            {"episodes": [{"episode_index": 1, "length": 5, "stages": [{"frame": 1, "label": 3}]}]},
            "label 3 is not a string",
        ),
        (
            {"episodes": [{"episode_index": 1, "length": 5, "stages": [1]}] * 2},
            "episode 1 is annotated twice",
        ),
    ],
)
def test_parse_errors(data, message):
    with pytest.raises(ValueError, match=message):
        parse_annotations(data)


def test_file_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.yaml"):
        load_annotations(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="bad.json: cannot parse annotations"):
        load_annotations(bad)


def test_check_lengths():
    ann = make_annotations([(2, 10, [(3, None)])])
    ann.check_lengths({2: 10})
    with pytest.raises(ValueError, match="episode 2 has length 10 in the annotations but 12"):
        ann.check_lengths({2: 12})
    with pytest.raises(ValueError, match="annotated episode 2 is not in"):
        ann.check_lengths({1: 10})
