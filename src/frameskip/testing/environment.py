"""The process environment for tests and benchmarks that must never reach the network."""

from __future__ import annotations

from pathlib import Path


def offline_hub_env(base: Path) -> dict[str, str]:
    """Environment variables that keep every Hugging Face / LeRobot cache under ``base`` and
    the hub offline (set them before ``datasets`` / ``lerobot`` are imported)."""
    base = Path(base)
    return {
        "HF_HUB_OFFLINE": "1",
        "HF_DATASETS_OFFLINE": "1",
        "HF_HOME": str(base / "home"),
        "HF_DATASETS_CACHE": str(base / "datasets"),
        "HF_LEROBOT_HOME": str(base / "lerobot"),
    }
