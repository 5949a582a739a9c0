import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from frameskip.cli import dataset_label, main, rate


def test_demo_prints_a_summary_per_ratio():
    result = CliRunner().invoke(
        main, ["demo", "--source", "arrays", "--demos", "6", "--ratios", "0.2,1.0"]
    )
    assert result.exit_code == 0, result.output
    assert "6 synthetic trajectories" in result.output
    lines = [line for line in result.output.splitlines() if "│" in line]
    assert any(line.split("│")[1].strip() == "0.2" for line in lines)
    assert any(line.split("│")[1].strip() == "1" for line in lines)


def test_rates_read_well_at_any_size():
    assert rate(500, 0.01) == "50,000 frames/s"  # not "0.1 M frames/s", never "0.0 M"
    assert rate(7, 2.0) == "4 frames/s" and rate(2_400_000, 1.0) == "2.4 M frames/s"
    assert rate(10, 0.0) == "10000.0 M frames/s"  # no time measured: 1 ns
    small = CliRunner().invoke(main, ["demo", "--source", "arrays", "--demos", "1"])
    assert small.exit_code == 0 and " frames/s)" in small.output
    assert "(0.0 M frames/s)" not in small.output


def test_demo_rejects_bad_ratios_and_presets():
    bad = CliRunner().invoke(main, ["demo", "--source", "arrays", "--ratios", "0.2,abc"])
    assert bad.exit_code != 0 and "expected numbers" in bad.output
    bad = CliRunner().invoke(main, ["demo", "--source", "arrays", "--ratios", "1.5"])
    assert bad.exit_code == 2 and "ratio must be in (0, 1], got 1.5" in bad.output
    bad = CliRunner().invoke(main, ["demo", "--source", "arrays", "--preset", "nope"])
    assert bad.exit_code != 0 and "random" in bad.output


def test_score_then_info(lerobot_v30_real, tmp_path):
    out = tmp_path / "cache"
    result = CliRunner().invoke(
        main, ["score", str(lerobot_v30_real), "--ratios", "0.2,0.5", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    assert "8 episodes" in result.output and f"cache: {out}" in result.output
    assert "failures: 0" in result.output
    rows = {line.split("│")[1].strip() for line in result.output.splitlines() if "│" in line}
    assert {"0.2", "0.5", "1"} <= rows
    info = CliRunner().invoke(main, ["info", str(out)])
    assert info.exit_code == 0 and "preset full" in info.output


def test_the_summary_keeps_each_line_whole(lerobot_v30, tmp_path):
    out = tmp_path / ("cache-" + "x" * 60)  # a long path: its line is not wrapped either
    result = CliRunner().invoke(main, ["score", str(lerobot_v30), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert not result.output.startswith("\n")  # no blank line left by a progress bar
    lines = result.output.splitlines()
    assert f"cache: {out}" in lines
    (settings,) = [line for line in lines if line.startswith("preset full")]
    assert settings.endswith("VAC: off: VAC is uniform  TPI: gaussian")


def test_info_names_the_dataset_by_its_recorded_absolute_path(lerobot_v30, tmp_path, monkeypatch):
    shutil.copytree(lerobot_v30, tmp_path / "demo-ds")
    (tmp_path / "work").mkdir()
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "work")
    scored = CliRunner().invoke(main, ["score", "../demo-ds", "--out", "../c"])
    assert scored.exit_code == 0, scored.output
    monkeypatch.chdir(tmp_path / "elsewhere")
    info = CliRunner().invoke(main, ["info", "../c"])
    assert info.exit_code == 0, info.output
    assert "../demo-ds" not in info.output
    assert f"dataset: {(tmp_path / 'demo-ds').resolve()}\n" in info.output
    assert info.output.lstrip().startswith("demo-ds: 8 episodes")  # the table's title


def test_a_dataset_is_labelled_by_repo_id_and_absolute_root():
    named = {"name": "lerobot/pusht", "root": "/data/pusht", "repo_id": "lerobot/pusht"}
    assert dataset_label(named) == ("lerobot/pusht", "lerobot/pusht at /data/pusht")
    assert dataset_label({"name": "../ds", "root": "/w/ds", "repo_id": None}) == ("ds", "/w/ds")
    assert dataset_label({"name": "memory[3]", "root": None}) == ("memory[3]", "memory[3]")


def test_score_refuses_a_mismatched_cache_and_force_rebuilds(lerobot_v30, tmp_path):
    out = str(tmp_path / "c")
    assert CliRunner().invoke(main, ["score", str(lerobot_v30), "--out", out]).exit_code == 0
    bad = CliRunner().invoke(main, ["score", str(lerobot_v30), "--out", out, "--preset", "avi"])
    assert bad.exit_code == 1, bad.output
    assert f"cache {out} was built for something else" in bad.output
    assert "preserve_transitions: cache has True, asked False" in bad.output
    assert "pass --force" in bad.output
    ok = CliRunner().invoke(
        main, ["score", str(lerobot_v30), "--out", out, "--preset", "avi", "--force"]
    )
    assert ok.exit_code == 0, ok.output
    assert "preset avi" in ok.output


def test_annotate_then_score_with_gmm(lerobot_v30, tmp_path):
    ann = tmp_path / "stages.yaml"
    result = CliRunner().invoke(
        main, ["annotate", str(lerobot_v30), "--fraction", "0.5", "--out", str(ann)]
    )
    assert result.exit_code == 0, result.output
    assert "annotated 4 of 8 episodes (8 stage centres)" in result.output
    from frameskip.annotations import load_annotations

    labels = [s.label for e in load_annotations(ann).episodes for s in e.stages]
    assert labels == ["grasp", "release"] * 4
    scored = CliRunner().invoke(
        main,
        [
            "score",
            str(lerobot_v30),
            "--tpi",
            "gmm",
            "--annotations",
            str(ann),
            "--out",
            str(tmp_path / "c"),
        ],
    )
    assert scored.exit_code == 0, scored.output
    assert "TPI: gmm" in scored.output
    missing = CliRunner().invoke(
        main, ["score", str(lerobot_v30), "--tpi", "gmm", "--out", str(tmp_path / "d")]
    )
    assert missing.exit_code == 1 and "no stage annotations" in missing.output


def test_annotate_needs_gripper_dims(robomimic_hdf5, tmp_path, pick_place):
    from frameskip.testing import write_lerobot_v30_dataset

    root = write_lerobot_v30_dataset(
        tmp_path / "ds", pick_place, action_names=[f"a{i}" for i in range(7)]
    )
    result = CliRunner().invoke(main, ["annotate", str(root), "--out", str(tmp_path / "a.yaml")])
    assert result.exit_code == 1 and "pass --gripper-dims" in result.output
    result = CliRunner().invoke(
        main, ["annotate", str(root), "--gripper-dims", "-1", "--out", str(tmp_path / "a.yaml")]
    )
    assert result.exit_code == 0, result.output


def test_score_bad_dataset(tmp_path):
    (tmp_path / "empty").mkdir()
    result = CliRunner().invoke(main, ["score", str(tmp_path / "empty")])
    assert result.exit_code == 1 and "expected one of" in result.output


@pytest.mark.integration
@pytest.mark.slow
def test_demo_records_metaworld_scores_and_reports(tmp_path, hf_offline):
    pytest.importorskip("metaworld")
    out = tmp_path / "demo"
    result = CliRunner().invoke(
        main, ["demo", "--out", str(out), "--tasks", "pick-place-v3", "--demos", "2"]
    )
    assert result.exit_code == 0, result.output
    assert "2 successful demonstrations of pick-place-v3" in result.output
    assert "VAC: pixels" in result.output and "failures: 0" in result.output
    assert (out / "report" / "index.html").is_file()


def test_verify_command_passes_a_good_cache_and_names_a_broken_file(tmp_path, pick_place):
    from frameskip.cache import Cache
    from frameskip.cache.format import read_pointer
    from frameskip.sources import MemorySource

    source = MemorySource([e["actions"] for e in pick_place], gripper_dims=[6])
    Cache.build(source, ratios=[0.2], out=tmp_path / "c")
    for level in ("full", "structure", "headers"):
        ok = CliRunner().invoke(main, ["verify", str(tmp_path / "c"), "--level", level])
        assert ok.exit_code == 0, ok.output
        assert f"verified ({level})" in ok.output
    file = tmp_path / "c" / read_pointer(tmp_path / "c") / "scores" / "avi.npy"
    os.chmod(file, 0o644)  # a build leaves it read-only
    np.save(file, np.load(file)[::-1].copy())  # same size, same range: only the checksum
    bad = CliRunner().invoke(main, ["verify", str(tmp_path / "c")])
    assert bad.exit_code == 1 and "scores/avi.npy fails its checksum" in bad.output
    assert "Traceback" not in bad.output
    assert (
        CliRunner().invoke(main, ["verify", str(tmp_path / "c"), "--level", "headers"]).exit_code
        == 0
    )


def _bad_inputs(tmp_path):
    (tmp_path / "empty").mkdir()
    generation = tmp_path / "corrupt-cache" / ("gen-" + "0" * 32)
    generation.mkdir(parents=True)
    (generation.parent / "CURRENT").write_text(generation.name)
    (generation / "manifest.json").write_text("{broken")
    files = {
        "key.yaml": "importance: {alpah: 1}\n",
        "value.yaml": "importance: {vac_eps: x}\n",
        "broken.yaml": "importance: {alpha: [1\n",
        "ann.yaml": "format: other/2\nepisodes: []\n",
    }
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    return tmp_path


@pytest.mark.parametrize(
    "args, code, message",
    [
        (["score", "{tmp}/empty"], 1, "{tmp}/empty has no meta/info.json; expected one of"),
        (["score", "{tmp}/missing"], 1, "{tmp}/missing does not exist; expected one of"),
        (["score", "{tmp}/missing", "--revision", "v3.0"], 1, "'{tmp}/missing' is not one"),
        (["info", "{tmp}/corrupt-cache"], 1, "manifest.json is not JSON"),
        (["score", "{ds}", "--ratios", "0.2,abc"], 2, "expected numbers like '0.1,0.2,1.0'"),
        (["score", "{ds}", "--ratios", "0"], 2, "retention ratio must be in (0, 1], got 0.0"),
        (["score", "{ds}", "--gripper-dims", "x"], 2, "expected integers like '6'"),
        (["score", "{ds}", "--config", "{tmp}/key.yaml"], 1, "unknown importance key(s) 'alpah'"),
        (
            ["score", "{ds}", "--config", "{tmp}/value.yaml"],
            1,
            "{tmp}/value.yaml: importance.vac_eps must be a finite number > 0.0, got 'x'\n",
        ),
        (
            ["score", "{ds}", "--config", "{tmp}/broken.yaml"],
            1,
            "{tmp}/broken.yaml: cannot parse the configuration: expected ',' or ']'",
        ),
        (
            ["score", "{ds}", "--tpi", "gmm", "--annotations", "{tmp}/ann.yaml"],
            1,
            "unsupported annotation format 'other/2'; expected 'frameskip-annotations/1'\n",
        ),
        (["score", "{ds}", "--action-key", "nope"], 1, "action key 'nope' is not a feature"),
        (["score", "{ds}", "--vac", "clip"], 1, "unknown VAC encoder 'clip'; valid: dinov2"),
        (["inspect", "{tmp}/corrupt-cache", "-e", "0", "--out", "{tmp}/x.png"], 1, "is not JSON"),
    ],
)
def test_bad_input_gives_one_clear_line(lerobot_v30, tmp_path, args, code, message):
    tmp = _bad_inputs(tmp_path)
    fill = {"tmp": str(tmp), "ds": str(lerobot_v30)}
    result = CliRunner().invoke(main, [a.format(**fill) for a in args])
    assert result.exit_code == code, result.output
    assert isinstance(result.exception, SystemExit), result.exception  # nothing escaped
    assert message.format(**fill) in result.output  # the message as written, quotes kept
    assert "Traceback" not in result.output and "Aborted" not in result.output


def test_a_truncated_cache_array_is_an_error_not_aborted(tmp_path, pick_place):
    from frameskip import Cache

    cache = Cache.build([ep["actions"] for ep in pick_place[:3]], ratios=[0.2], out=tmp_path / "c")
    os.chmod(cache.generation_path / "episodes.npy", 0o644)  # a build leaves it read-only
    (cache.generation_path / "episodes.npy").write_bytes(b"")  # truncated to nothing
    result = CliRunner().invoke(main, ["info", str(cache.path)])
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit)
    assert result.output.startswith("Error: ") and result.output.count("\n") == 1
    assert f"{cache.generation}/episodes.npy has 0 bytes" in result.output
    assert "Aborted" not in result.output and "Traceback" not in result.output


def test_bench_is_reachable_through_frameskip():
    result = CliRunner().invoke(main, ["bench", "--help"])
    assert result.exit_code == 0, result.output
    assert "collect" in result.output and "run" in result.output and "table" in result.output
    assert "bench" in CliRunner().invoke(main, ["--help"]).output


def test_bench_without_the_harness_names_the_install_step(monkeypatch):
    import sys

    for name in [m for m in sys.modules if m.startswith("frameskip_metaworld")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "frameskip_metaworld", None)  # import fails
    result = CliRunner().invoke(main, ["bench", "run", "--config", "smoke"])
    assert result.exit_code == 2  # a missing optional package, as for the extras
    assert "pip install -e benchmarks/metaworld" in result.output


def test_the_demos_default_folder_is_ignored_by_git():
    root = Path(__file__).resolve().parents[1]
    if not (root / ".git").exists():
        pytest.skip("not a git checkout")
    (out,) = [p.default for p in main.commands["demo"].params if p.name == "out"]
    done = subprocess.run(
        ["git", "check-ignore", "-q", f"{out}/report/index.html"], cwd=root, timeout=60
    )
    assert done.returncode == 0, f"{out}/ (what `make demo` writes) is not in .gitignore"


def test_info_reports_the_near_static_share_by_head_tail_and_internal(tmp_path):
    from frameskip import Cache
    from frameskip.sources import MemorySource

    rng = np.random.default_rng(0)
    episodes = []
    for head, tail in ((10, 30), (0, 0)):
        moving = np.cumsum(rng.uniform(0.5, 1.0, size=(60, 3)), axis=0)
        a = np.concatenate(
            [np.repeat(moving[:1], head, 0), moving, np.repeat(moving[-1:], tail, 0)]
        )
        episodes.append(a)
    cache = Cache.build(MemorySource(episodes), ratios=[0.2], out=tmp_path / "c")
    info = CliRunner().invoke(main, ["info", str(tmp_path / "c")])
    assert info.exit_code == 0, info.output
    (line,) = [x for x in info.output.splitlines() if x.startswith("near-static")]
    # 11 head frames (the first moving frame's change is 0 too), 30 tail, of 160
    assert "25.6% of frames (head 6.9%, tail 18.8%, internal 0.0%)" in line
    assert "most: 0 (41%), 1 (0%)" in line and "frameskip trim" in line
    assert cache.num_frames == 160


def test_score_and_info_say_when_forced_keeps_exceed_a_ratios_budget(tmp_path):
    from frameskip.testing import write_lerobot_v30_dataset

    rng = np.random.default_rng(0)
    episodes = []
    for _ in range(3):
        actions = rng.normal(size=(100, 4)) * 0.01
        actions[:, 3] = (np.arange(100) // 3) % 2  # a gripper that moves every 3 steps
        episodes.append(actions)
    root = write_lerobot_v30_dataset(
        tmp_path / "data", episodes, action_names=["x", "y", "z", "gripper"]
    )
    out = tmp_path / "cache"
    args = ["score", str(root), "--ratios", "0.1,0.2,0.9", "--out", str(out)]
    for run in (CliRunner().invoke(main, args), CliRunner().invoke(main, ["info", str(out)])):
        assert run.exit_code == 0, run.output
        lines = [line for line in run.output.splitlines() if "exceed the budget" in line]
        assert [line.split(":")[0] for line in lines] == ["r=0.1", "r=0.2"], run.output
        assert lines[0].startswith(
            "r=0.1: forced keeps exceed the budget in 3 of 3 episodes: 102 frames kept where "
            "r=0.1 allows 30 (34.0% of the frames"
        )


def test_score_says_the_idle_selection_ignores_the_ratio(tmp_path):
    from frameskip.cache.build import build_cache
    from frameskip.sources import MemorySource

    rng = np.random.default_rng(1)
    moving = np.cumsum(rng.uniform(0.5, 1.0, size=(40, 3)), axis=0)
    still = np.concatenate([np.repeat(moving[:1], 20, 0), moving, np.repeat(moving[-1:], 20, 0)])

    build_cache(MemorySource([still]), config="idle-trim", ratios=[0.1, 0.2], out=tmp_path / "c")
    info = CliRunner().invoke(main, ["info", str(tmp_path / "c")])
    assert info.exit_code == 0, info.output
    # 21 head frames (the first moving frame repeats the last still one) and 20 tail
    kept = (80 - 21 - 20) / 80
    assert (
        f"keeps the frames that are not near-static ({kept:.3f} of the frames here)" in info.output
    )


def test_the_near_static_share_of_a_very_large_cache_is_left_to_trim(tmp_path, monkeypatch):
    from frameskip import Cache
    from frameskip import cli as cli_module
    from frameskip.sources import MemorySource

    rng = np.random.default_rng(2)
    Cache.build(MemorySource([rng.normal(size=(30, 3))]), ratios=[0.2], out=tmp_path / "c")
    monkeypatch.setattr(cli_module, "IDLE_SUMMARY_FRAMES", 29)
    info = CliRunner().invoke(main, ["info", str(tmp_path / "c")])
    assert info.exit_code == 0, info.output
    assert "near-static share: not computed for 30 frames (over 29)" in info.output
