"""benchmarks/run_all.sh: every benchmark script is in its default list, and a failure
shows in its exit status and summary."""

import os
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "benchmarks" / "run_all.sh"


def test_the_default_list_names_every_benchmark():
    listed = re.search(r'ONLY=\$\{ONLY:-"([^"]*)"\}', SCRIPT.read_text())
    assert listed, "run_all.sh has no default ONLY list"
    scripts = {p.stem.removeprefix("bench_") for p in (ROOT / "benchmarks").glob("bench_*.py")}
    assert set(listed.group(1).split()) == scripts


def run_all(logs: Path, only: str, python: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "ONLY": only, "PYTHON": python}
    return subprocess.run(
        ["bash", str(SCRIPT), str(logs)], cwd=ROOT, env=env, capture_output=True, timeout=60
    )


def test_a_missing_benchmark_fails_the_run_and_is_named(tmp_path):
    assert run_all(tmp_path / "logs", "no_such_thing", "python3").returncode == 1
    summary = (tmp_path / "logs" / "summary.txt").read_text()
    assert "no benchmark benchmarks/bench_no_such_thing.py" in summary


def test_a_failing_benchmark_fails_the_run_with_its_exit_status(tmp_path):
    # a stand-in interpreter that fails: the script must report rc 3 and exit 1
    fake = tmp_path / "python"
    fake.write_text("#!/bin/sh\necho broken >&2\nexit 3\n")
    fake.chmod(0o755)
    assert run_all(tmp_path / "logs", "core", str(fake)).returncode == 1
    logs = tmp_path / "logs"
    assert "core: rc 3" in (logs / "summary.txt").read_text()
    assert (logs / "core.log").read_text().strip() == "broken"
