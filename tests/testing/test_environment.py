from frameskip.testing.environment import offline_hub_env


def test_offline_hub_env_keeps_every_cache_under_the_base(tmp_path):
    env = offline_hub_env(tmp_path)
    assert env["HF_HUB_OFFLINE"] == env["HF_DATASETS_OFFLINE"] == "1"
    for name in ("HF_HOME", "HF_DATASETS_CACHE", "HF_LEROBOT_HOME"):
        assert env[name].startswith(str(tmp_path) + "/")
    assert len({env[n] for n in ("HF_HOME", "HF_DATASETS_CACHE", "HF_LEROBOT_HOME")}) == 3


def test_offline_hub_restores_the_environment(tmp_path, monkeypatch):
    import os

    from frameskip.testing.environment import offline_hub

    monkeypatch.setenv("HF_HOME", "/somewhere")
    monkeypatch.delenv("HF_LEROBOT_HOME", raising=False)
    with offline_hub(tmp_path) as base:
        assert base == tmp_path and os.environ["HF_HOME"].startswith(str(tmp_path))
    assert os.environ["HF_HOME"] == "/somewhere" and "HF_LEROBOT_HOME" not in os.environ


def test_without_modules_env_makes_modules_look_uninstalled(tmp_path):
    import subprocess
    import sys

    from frameskip.testing.environment import without_modules_env

    env = without_modules_env(tmp_path, ["json.decoder", "csv"], env={"PYTHONPATH": "/elsewhere"})
    assert env["PYTHONPATH"].split(":") == [str(tmp_path), "/elsewhere"]
    code = (
        "import importlib.util\n"
        "assert importlib.util.find_spec('csv') is None\n"
        "try:\n    import json\nexcept ModuleNotFoundError as e:\n    print(e.name)\n"
        "import math; print(math.floor(2.5))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["json", "2"]
