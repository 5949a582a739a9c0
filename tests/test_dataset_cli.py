"""The dataset-writing commands (frameskip.dataset_cli): ``frameskip trim``."""

import json

import pytest
from click.testing import CliRunner

from frameskip.cli import main
from frameskip.trim import TRIM_FILE


@pytest.fixture(scope="module")
def idle_dataset(tmp_path_factory, hf_offline):
    pytest.importorskip("lerobot")
    from frameskip.testing import make_lerobot_demo_dataset

    root = tmp_path_factory.mktemp("idle-cli") / "ds"
    return make_lerobot_demo_dataset(root, n_episodes=2, image_size=32, idle_head=9, idle_tail=15)


@pytest.mark.integration
def test_dry_run_prints_the_table_and_writes_nothing(idle_dataset, tmp_path):
    out = tmp_path / "new"
    res = CliRunner().invoke(main, ["trim", str(idle_dataset), "--out", str(out), "--dry-run"])
    assert res.exit_code == 0, res.output
    assert "<= 0.05 x the episode's 95th-percentile motion, in runs of >= 5" in res.output
    assert "head cut" in res.output and "% cut" in res.output
    assert not out.exists()


@pytest.mark.integration
def test_trim_writes_a_dataset_and_refuses_to_write_it_twice(idle_dataset, tmp_path):
    out = tmp_path / "new"
    args = ["trim", str(idle_dataset), "--out", str(out), "--internal", "4"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    assert "wrote" in res.output and "2 episodes" in res.output
    record = json.loads((out / TRIM_FILE).read_text())
    assert record["criterion"]["internal"] == 4
    assert all(r["head"] >= 9 and r["tail"] >= 15 for r in record["episodes"])
    again = CliRunner().invoke(main, args)
    assert again.exit_code != 0 and "already exists" in again.output
    assert len(again.output.strip().splitlines()) == 1


def test_trim_needs_an_output_or_a_dry_run(idle_dataset):
    res = CliRunner().invoke(main, ["trim", str(idle_dataset)])
    assert res.exit_code == 2 and "--out NEW" in res.output


def test_a_v21_dataset_is_refused_in_one_line(lerobot_v21, tmp_path):
    res = CliRunner().invoke(main, ["trim", str(lerobot_v21), "--out", str(tmp_path / "n")])
    assert res.exit_code == 1
    assert "lerobot-v2.1; trim writes LeRobot v3.0 datasets" in res.output
    assert len(res.output.strip().splitlines()) == 1


@pytest.mark.integration
def test_export_writes_the_columns_and_refuses_a_cache_of_other_data(
    idle_dataset, lerobot_v30_real, tmp_path
):
    from frameskip import Cache
    from frameskip.export import read_columns

    cache = Cache.build(idle_dataset, ratios=[0.2, 1.0], out=tmp_path / "cache")
    out = tmp_path / "new"
    args = ["export", str(idle_dataset), "--cache", str(cache.path), "--out", str(out)]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    assert f"config {cache.config_hash}" in res.output
    assert read_columns(out)["frameskip.keep_r0.2"].sum() == len(cache.retained_global(0.2)[0])
    other = Cache.build(lerobot_v30_real, ratios=[0.2], out=tmp_path / "other")
    args = ["export", str(idle_dataset), "--cache", str(other.path), "--out", str(tmp_path / "n")]
    refused = CliRunner().invoke(main, args)
    assert refused.exit_code == 1 and "fingerprints differ" in refused.output
    assert not (tmp_path / "n").exists()
