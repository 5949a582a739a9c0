import json
import subprocess
import sys

import pytest

import frameskip
from frameskip.config import (
    FrameSkipConfig,
    ImportanceConfig,
    PruningConfig,
    preset,
    resolve_config,
)


def test_default_is_the_papers_main_setting():
    cfg = FrameSkipConfig()
    assert cfg.preset == "full"
    imp, pr = cfg.importance, cfg.pruning
    assert (imp.alpha, imp.beta, imp.gamma) == (0.6, 0.2, 0.2)
    assert (imp.avi_window, imp.avi_lambda, imp.tpi_sigma2) == (3, 0.1, 0.2)
    assert (imp.vac_max_frames, imp.vac_clip_percentile, imp.gmm_components) == (16, 95.0, 3)
    assert imp.use_avi and imp.use_vac and imp.use_tpi and imp.gripper_factor
    assert pr.k_min == 5 and pr.preserve_transitions and pr.max_gap is None


@pytest.mark.parametrize(
    "name, cues, factor, preserve, selection",
    [
        ("random", (True, False, False), False, False, "random"),
        ("avi", (True, False, False), False, False, "importance"),
        ("avi+tpi", (True, False, True), False, False, "importance"),
        ("avi+vac", (True, True, False), False, False, "importance"),
        ("avi+vac+tpi", (True, True, True), False, False, "importance"),
        ("full", (True, True, True), True, True, "importance"),
    ],
)
def test_presets(name, cues, factor, preserve, selection):
    cfg = frameskip.preset(name)
    imp = cfg.importance
    assert (imp.use_avi, imp.use_vac, imp.use_tpi) == cues
    assert imp.gripper_factor is factor
    assert cfg.pruning.preserve_transitions is preserve
    assert cfg.pruning.selection == selection
    assert resolve_config(name) == cfg


def test_unknown_preset_and_keys_list_the_valid_ones():
    with pytest.raises(ValueError, match="unknown preset 'fast'; valid: random, avi"):
        frameskip.preset("fast")
    with pytest.raises(ValueError, match=r"unknown config key\(s\) 'schedule'; valid: preset"):
        FrameSkipConfig.from_dict({"schedule": {}})
    with pytest.raises(ValueError, match=r"unknown importance key\(s\) 'alpah'.*valid: use_avi"):
        FrameSkipConfig.from_dict({"importance": {"alpah": 1}})


@pytest.mark.parametrize(
    "section, values, message",
    [
        ("importance", {"alpha": -1}, "importance.alpha must be a finite number >= 0"),
        ("importance", {"avi_window": 0}, "importance.avi_window must be an integer >= 1"),
        ("importance", {"action_scaling": "z"}, "unknown importance.action_scaling 'z'"),
        ("importance", {"tpi_sigma2": 0}, "importance.tpi_sigma2 must be a finite number > 0"),
        ("importance", {"use_avi": False, "use_vac": False, "use_tpi": False}, "at least one"),
        ("pruning", {"k_min": 0}, "pruning.k_min must be an integer >= 1"),
        ("pruning", {"max_gap": 0}, "pruning.max_gap must be an integer >= 1"),
        ("pruning", {"selection": "topk"}, "unknown pruning.selection 'topk'"),
        ("pruning", {"action_change_fraction": 2}, "<= 1.0"),
    ],
)
def test_validation(section, values, message):
    with pytest.raises(ValueError, match=message):
        FrameSkipConfig.from_dict({section: values})


def test_load_yaml_and_json(tmp_path):
    (tmp_path / "c.yaml").write_text("preset: avi+tpi\npruning:\n  max_gap: 12\n")
    cfg = FrameSkipConfig.load(tmp_path / "c.yaml")
    assert cfg.preset == "avi+tpi" and cfg.pruning.max_gap == 12
    assert not cfg.importance.use_vac
    (tmp_path / "c.json").write_text(json.dumps(cfg.to_dict()))
    assert FrameSkipConfig.load(tmp_path / "c.json") == cfg
    (tmp_path / "bad.yaml").write_text("importance: {beta: nope}\n")
    with pytest.raises(ValueError, match=r"bad.yaml: importance.beta must be a finite number"):
        FrameSkipConfig.load(tmp_path / "bad.yaml")
    (tmp_path / "c.toml").write_text("")
    with pytest.raises(ValueError, match="must end in .yaml, .yml or .json"):
        FrameSkipConfig.load(tmp_path / "c.toml")


def test_hash_is_stable_across_processes_and_covers_result_fields():
    cfg = FrameSkipConfig()
    code = "import frameskip; print(frameskip.FrameSkipConfig().hash())"
    other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert other.stdout.strip() == cfg.hash()
    assert len(cfg.hash()) == 16
    changed = [
        FrameSkipConfig(importance=ImportanceConfig(alpha=0.5)),
        FrameSkipConfig(importance=ImportanceConfig(vac_max_frames=8)),
        FrameSkipConfig(pruning=PruningConfig(k_min=3)),
        FrameSkipConfig(pruning=PruningConfig(max_gap=10)),
        frameskip.preset("avi"),
    ]
    hashes = {c.hash() for c in changed}
    assert cfg.hash() not in hashes and len(hashes) == len(changed)
    # Only fields that change results are hashed: the preset *name* is a label.
    assert FrameSkipConfig(preset="custom-label").hash() == cfg.hash()
    assert FrameSkipConfig.from_dict(cfg.to_dict()).hash() == cfg.hash()


def test_robust_preset_is_full_with_the_median_filter_and_off_keeps_old_hashes():
    robust, full = preset("robust"), preset("full")
    assert robust.importance.action_filter == 7 and full.importance.action_filter == 1
    assert robust.pruning == full.pruning
    assert FrameSkipConfig().importance.action_filter == 1  # the paper's method by default
    # off, the option is not hashed, so caches built before it existed still match
    assert "action_filter" not in full.hash_fields()["importance"]
    assert robust.hash_fields()["importance"]["action_filter"] == 7
    assert robust.hash() != full.hash()
    with pytest.raises(ValueError, match="odd"):
        FrameSkipConfig.from_dict({"importance": {"action_filter": 4}})
    with pytest.raises(ValueError, match="action_filter"):
        FrameSkipConfig.from_dict({"importance": {"action_filter": 0}})
