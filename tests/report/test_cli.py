import numpy as np
from click.testing import CliRunner
from PIL import Image

from frameskip.report.cli import COMMANDS, compare_command, inspect_command, report_command


def run(command, args):
    result = CliRunner().invoke(command, [str(a) for a in args])
    return result


def test_commands_are_named_for_the_main_group():
    assert [c.name for c in COMMANDS] == ["inspect", "report", "compare"]


def test_inspect_writes_the_figure_with_thumbnails(real_full, lerobot_v30_real, tmp_path):
    out = tmp_path / "figs" / "ep1.png"
    result = run(
        inspect_command,
        [real_full.path, "--episode", 1, "--dataset", lerobot_v30_real, "--dpi", 50, "--out", out],
    )
    assert result.exit_code == 0, result.output
    assert f"episode 1 -> {out}" in result.output
    from frameskip.idle import idle_table
    from frameskip.report.stats import cache_idle

    row = idle_table(*cache_idle(real_full))[real_full.position(1)]
    assert f"episode 1: near-static {row['share']:.0%} of {row['frames']} frames" in result.output
    image = np.asarray(Image.open(out).convert("RGB"))
    assert image.shape[1] == 600 and image.std() > 20  # 12 in at 50 dpi


def test_inspect_ratios_and_errors(real_full, memory_cache, tmp_path):
    out = tmp_path / "a.png"
    ok = run(inspect_command, [real_full.path, "-e", 0, "--ratios", "0.15,0.3", "--out", out])
    assert ok.exit_code == 0, ok.output
    assert out.is_file()
    no_data = run(inspect_command, [memory_cache.path, "-e", 0, "--dpi", 40, "--out", out])
    assert no_data.exit_code == 0 and "without thumbnails" in no_data.output
    missing = run(inspect_command, [real_full.path, "-e", 99, "--out", out])
    assert missing.exit_code == 1 and "episode 99 is not in the cache" in missing.output
    bad = run(inspect_command, [real_full.path, "-e", 0, "--ratios", "0,2", "--out", out])
    assert bad.exit_code == 2 and "(0, 1]" in bad.output
    not_a_cache = run(inspect_command, [tmp_path, "-e", 0, "--out", out])
    assert not_a_cache.exit_code == 1 and "CURRENT is missing" in not_a_cache.output


def test_report_command(real_full, tmp_path):
    out = tmp_path / "site"
    result = run(report_command, [real_full.path, "--out", out, "--episodes", 2, "--dpi", 40])
    assert result.exit_code == 0, result.output
    assert "2 of 8 episodes" in result.output
    assert (out / "index.html").is_file()
    assert len(list(out.glob("episode-*.html"))) == 2
    everything = run(
        report_command,
        [real_full.path, "--out", tmp_path / "all", "--episodes", -1, "--thumbnails", 0],
    )
    assert everything.exit_code == 0, everything.output
    assert len(list((tmp_path / "all").glob("episode-*.html"))) == 8


def test_compare_command(real_full, real_avi, tmp_path):
    same = run(compare_command, [real_full.path, real_full.path])
    assert same.exit_code == 0, same.output
    rows = [line.split() for line in same.output.splitlines() if line.strip()[:3] in ("0.1", "0.2")]
    assert rows and all(row[4] == "1.000" for row in rows)

    plot = tmp_path / "cmp.png"
    diff = run(compare_command, [real_full.path, real_avi.path, "--per-episode", "--plot", plot])
    assert diff.exit_code == 0, diff.output
    assert "per episode" in diff.output and "J @ 0.2" in diff.output
    assert plot.is_file() and Image.open(plot).size[0] > 100
    only = run(compare_command, [real_full.path, real_avi.path, "--ratios", "0.3"])
    assert only.exit_code == 0, only.output
    shown = [line.split()[0] for line in only.output.splitlines() if line.strip()[:2] == "0."]
    assert shown == ["0.3"]


def test_inspect_warns_when_the_dataset_changed_since_the_build(
    robomimic_hdf5, copy_dataset, tmp_path
):
    import h5py

    from frameskip import Cache

    path = copy_dataset(robomimic_hdf5)
    cache = Cache.build(path, ratios=[0.2], out=tmp_path / "c")
    out = tmp_path / "a.png"
    clean = run(inspect_command, [cache.path, "-e", 0, "--dataset", path, "--out", out])
    assert clean.exit_code == 0 and "no longer matches" not in clean.output
    with h5py.File(path, "r+") as f:
        demo = sorted(f["data"])[0]
        f["data"][demo]["actions"][3, 0] += 0.25
    changed = run(inspect_command, [cache.path, "-e", 0, "--dataset", path, "--out", out])
    assert changed.exit_code == 0, changed.output
    assert "warning: the dataset" in changed.output and "action values differ" in changed.output


def test_inspect_and_report_find_a_repo_id_dataset_again_from_the_cache_alone(
    lerobot_v30_real, tmp_path
):
    """A cache scored from a repo id names its dataset by that id: copied to a machine whose
    HF_LEROBOT_HOME is elsewhere (the recorded root is gone), it finds the dataset there."""
    import os
    import shutil
    import subprocess
    import sys

    from frameskip import Cache
    from frameskip.sources import DatasetOrigin, open_source

    repo_id = "local/moved"
    first, second = tmp_path / "home-a", tmp_path / "home-b"
    shutil.copytree(lerobot_v30_real, first / repo_id)
    source = open_source(first / repo_id)
    source.origin = DatasetOrigin(repo_id)  # as `frameskip score local/moved` records it
    cache = Cache.build(source, ratios=[0.2], out=tmp_path / "cache")
    (second / "local").mkdir(parents=True)
    shutil.move(first / repo_id, second / repo_id)

    def frameskip(*args, home):
        env = {**os.environ, "HF_LEROBOT_HOME": str(home), "OMP_NUM_THREADS": "1"}
        cmd = [sys.executable, "-m", "frameskip", *map(str, args)]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)

    fig = tmp_path / "ep1.png"
    found = frameskip("inspect", cache.path, "-e", 1, "--dpi", 40, "--out", fig, home=second)
    assert found.returncode == 0, found.stderr
    assert "without thumbnails" not in found.stdout and fig.is_file()
    site = tmp_path / "site"
    report = frameskip(
        "report", cache.path, "--out", site, "--episodes", 1, "--dpi", 40, home=second
    )
    assert report.returncode == 0, report.stderr
    index = (site / "index.html").read_text()
    assert "Tasks unknown" not in index and "not available" not in index
    # Nowhere to be found (and offline): drawn without the dataset, saying why.
    lost = frameskip("inspect", cache.path, "-e", 1, "--dpi", 40, "--out", fig, home=first)
    assert lost.returncode == 0, lost.stderr
    assert "without thumbnails" in lost.stdout
    assert f"LeRobot dataset {repo_id} is not on disk at {first / repo_id}" in lost.stderr
