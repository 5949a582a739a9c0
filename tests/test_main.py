"""``python -m frameskip`` (frameskip/__main__.py) runs the command line."""

import subprocess
import sys

import frameskip


def test_python_dash_m_runs_the_command_line():
    done = subprocess.run(
        [sys.executable, "-m", "frameskip", "--version"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"frameskip, version {frameskip.__version__}"
    bad = subprocess.run(
        [sys.executable, "-m", "frameskip", "info", "/nonexistent/cache"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and "does not exist" in bad.stderr
    assert "Traceback" not in bad.stderr
