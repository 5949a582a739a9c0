"""The smoke configuration end to end (collect, score, train, evaluate, tables) and resume."""

import json
from pathlib import Path

import numpy as np
import pytest
from frameskip_metaworld.config import get_config

from frameskip.training.schedule import RatioSchedule


def test_smoke_pipeline_end_to_end(smoke_run):
    out, output = smoke_run
    cfg = get_config("smoke")
    collection = json.loads((out / "data" / "collection.json").read_text())
    assert collection["per_task"]["pick-place-v3"]["kept"] == cfg.collect.demos_per_task
    info = json.loads((out / "data" / "dataset" / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["features"]["action"]["names"] == ["dx", "dy", "dz", "gripper"]
    assert any(k.startswith("observation.images.") for k in info["features"])
    assert (out / "data" / "stages.yaml").is_file()
    runs = sorted((out / "runs").glob("*.json"))
    assert len(runs) == len(cfg.runs())
    record = json.loads(runs[0].read_text())
    assert len(record["episodes"]["pick-place-v3"]["success"]) == cfg.eval.episodes
    pruned = json.loads((out / "runs" / "full-r0.2-w40-s200-seed0.json").read_text())
    ratios = RatioSchedule(warmup_steps=40, pruned_ratio=0.2).ratio(np.arange(200))
    expected = {"1": int((ratios == 1.0).sum()), "0.2": int((ratios == 0.2).sum())}
    assert pruned["train"]["ratio_steps"] == expected
    assert pruned["train"]["distinct_frames"]["0.2"] <= 0.25 * pruned["train"]["frames_total"]
    assert "Table 5" in output and "Table 3" in output and "Success versus steps" in output
    for name in ("table5", "table3", "curves", "retention_analysis"):
        assert (out / "tables" / f"{name}.json").is_file()
    # one run, evaluated at each checkpoint on the same episodes
    assert [c["step"] for c in pruned["checkpoints"]] == [100, 200]
    assert pruned["episodes"] == pruned["checkpoints"][-1]["episodes"]
    assert (out / "caches" / "full_gap8").is_dir()
    gap = json.loads((out / "runs" / "full_gap8-r0.2-w40-s200-seed0.json").read_text())
    assert gap["cache"]["config_hash"] != pruned["cache"]["config_hash"]


def test_finished_runs_are_not_redone(smoke_run, monkeypatch):
    from frameskip_metaworld import runner

    out, _ = smoke_run
    cfg = get_config("smoke")
    assert runner.plan(cfg, out).jobs == []
    victim = out / "runs" / "full-r0.2-w40-s200-seed0.json"
    data = json.loads(victim.read_text())
    data["digest"] = "stale"
    victim.write_text(json.dumps(data))
    calls = []
    monkeypatch.setattr(runner, "execute", lambda job: calls.append(job.spec.run_id) or {})
    summary = runner.run_bench(cfg, out, workers=1)
    assert calls == ["full-r0.2-w40-s200-seed0"]
    assert summary["runs"]["reused"] == len(cfg.runs()) - 1


def test_table_command(smoke_run, tmp_path):
    from click.testing import CliRunner
    from frameskip_metaworld.cli import bench

    out, _ = smoke_run
    res = CliRunner().invoke(
        bench, ["table", "--config", "smoke", "--out", str(out), "--json-dir", str(tmp_path)]
    )
    assert res.exit_code == 0, res.output
    table5 = json.loads((tmp_path / "table5.json").read_text())
    rows = table5["tables"][0]["rows"]
    assert [r["variant"] for r in rows] == list(get_config("smoke").variants)
    assert table5["meta"]["vac_encoders"]
    # the timing is that of the runs the tables cover, summed from their own JSON
    covered = [
        json.loads(f.read_text())
        for f in (out / "runs").glob("*.json")
        if json.loads(f.read_text())["run_id"] in {s.run_id for s in get_config("smoke").runs()}
    ]
    seconds = table5["meta"]["seconds"]
    assert seconds["runs"] == len(covered) > 0
    assert seconds["run_compute"] == pytest.approx(sum(r["seconds"] for r in covered))
    assert seconds["evaluation"] == pytest.approx(sum(r["eval_seconds"] for r in covered))
    assert set(table5["meta"]["vac_encoders"]) == {Path(r["cache"]["path"]).name for r in covered}
    arm = next(r for r in rows if r["variant"] == "random")  # runs no other test touches
    assert arm["paired"]["n_seeds"] == 2 and len(arm["paired"]["per_seed"]) == 2
    # the paired figure printed is the one in the JSON
    assert f"{arm['paired']['mean']:+.3f}" in res.output
    curves = json.loads((tmp_path / "curves.json").read_text())["tables"][0]
    assert curves["checkpoints"] == [100, 200]
    assert [a["variant"] for a in curves["arms"]] == rows_names(rows)
    res = CliRunner().invoke(
        bench,
        ["table", "--config", "smoke", "--out", str(out), "--json-dir", str(tmp_path),
         "--plot", str(tmp_path / "curves.png")],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert (tmp_path / "curves.png").read_bytes()[:4] == b"\x89PNG"


def rows_names(rows):
    return [r["variant"] for r in rows]


def test_cli_import_is_cheap():
    import os
    import subprocess
    import sys

    code = (
        "import sys, frameskip_metaworld.cli; "
        "print(any(m in sys.modules for m in ('torch', 'metaworld', 'lerobot')))"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert res.stdout.strip() == "False", res.stderr


@pytest.mark.parametrize("name", ["default", "smoke"])
def test_configs_build(name):
    assert get_config(name).runs()


def test_tradeoff_command(smoke_run, tmp_path):
    from click.testing import CliRunner
    from frameskip_metaworld.cli import bench

    out, _ = smoke_run
    png = tmp_path / "tradeoff.png"
    args = ["tradeoff", "--config", "smoke", "--out", str(out), "--json-dir", str(tmp_path)]
    res = CliRunner().invoke(bench, [*args, "--plot", str(png)])
    assert res.exit_code == 0, res.output
    data = json.loads((tmp_path / "tradeoff.json").read_text())
    (entry,) = data["entries"]
    labels = [a["label"] for a in entry["arms"]]
    assert labels[0] == "full-frame" and "full@0.2" in labels and "random@0.2" in labels
    full = next(a for a in entry["arms"] if a["label"] == "full@0.2")
    assert full["random_match"] == "random@0.2" and 0.15 < full["achieved"] < 0.3
    rand = next(a for a in entry["arms"] if a["label"] == "random@0.2")  # runs no test touches
    assert rand["paired"][-1]["n_seeds"] == 2 and rand["first_move_median"] is not None
    assert {a["label"] for a in data["analysis"]["arms"]} >= {"full@0.2", "random@0.2"}
    assert 0 <= data["analysis"]["near_static"]["share"] < 1
    assert "| full@0.2 |" in res.output and "top-10% share" in res.output
    assert png.stat().st_size > 10_000


def test_events_can_be_rederived(smoke_run, tmp_path):
    import shutil

    from frameskip_metaworld.collect import SIGNALS_FILE, Collection, refresh_events

    out, _ = smoke_run
    before = Collection.load(out / "data").episodes
    assert refresh_events(out / "data").episodes == before  # from the stored signals
    copy = tmp_path / "data"
    copy.mkdir()
    for name in ("collection.json", "stages.yaml"):
        shutil.copy(out / "data" / name, copy / name)
    assert not (copy / SIGNALS_FILE).exists()
    assert refresh_events(copy).episodes == before  # by replaying the seeds
    assert (copy / SIGNALS_FILE).is_file()
