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
