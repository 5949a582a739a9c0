import json
import os
import re
import shutil
import signal
import subprocess
import tempfile
import time
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from frameskip.report import stats
from frameskip.report.html import build_report


class _Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs: list[str] = []
        self.tags: set[str] = set()

    def handle_starttag(self, tag, attrs):
        self.tags.add(tag)
        for name, value in attrs:
            if name in ("src", "href") and value is not None:
                self.refs.append(value)


def links(page: Path) -> _Links:
    parser = _Links()
    parser.feed(page.read_text(encoding="utf-8"))
    return parser


def assert_offline(page: Path) -> None:
    """Every referenced asset is a relative path to a file of the report; no script."""
    parsed = links(page)
    assert "script" not in parsed.tags and "link" not in parsed.tags
    text = page.read_text(encoding="utf-8")
    assert not re.search(r"(src|href)=\"(https?:)?//", text)
    assert "@import" not in text and "url(" not in text
    for ref in parsed.refs:
        assert not re.match(r"^[a-z]+:", ref), ref
        assert (page.parent / ref.split("#")[0]).is_file(), ref


@pytest.fixture(scope="module")
def report(real_full, lerobot_v30_real, tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "site"
    calls = []
    result = build_report(
        real_full,
        out,
        dataset=lerobot_v30_real,
        episodes=3,
        seed=1,
        max_thumbnails=6,
        dpi=60,
        progress=lambda stage, done, total: calls.append((stage, done, total)),
    )
    return result, calls


def test_report_pages_and_offline_assets(report, real_full):
    result, calls = report
    assert result.index.name == "index.html" and result.index.is_file()
    np.testing.assert_array_equal(result.sampled, stats.sample_episodes(real_full.episodes, 3, 1))
    assert len(result.episode_pages) == 3
    assert_offline(result.index)
    for page in result.episode_pages.values():
        assert_offline(page)
    index_refs = links(result.index).refs
    for page in result.episode_pages.values():
        assert page.name in index_refs
    assert ("episodes", 3, 3) in calls and ("summary", 4, 4) in calls


def test_summary_page_content(report, real_full):
    result, _ = report
    text = " ".join(result.index.read_text(encoding="utf-8").split())
    for section in ("dataset", "achieved", "tasks", "correlation", "failures", "episodes"):
        assert f'<section id="{section}">' in text
    assert "8 episodes" in text or ">8<" in text
    for r in ("0.1", "0.2", "0.5"):
        assert f"<td>{r}</td>" in text
    assert "put the red cube in the blue bin" in text  # retention per task
    assert "No failures." in text
    assert "3 of 8 episodes, sampled with seed 1" in text
    for name in ("achieved.png", "gaps.png", "correlation.png"):
        assert f"img/{name}" in text
    summary = json.loads((result.index.parent / "summary.json").read_text())
    assert [r["ratio"] for r in summary["ratios"]] == [0.1, 0.2, 0.5]
    kept = {r["ratio"]: r["kept_frames"] for r in summary["ratios"]}
    assert kept[0.2] == int(real_full.view(0.2).offsets[-1])
    assert sum(t["episodes"] for t in summary["tasks"]) == 8
    assert summary["correlation"]["cues"] == ["avi", "vac", "tpi", "gripper", "combined"]
    vac_row = summary["correlation"]["matrix"][1]
    assert vac_row == [None] * 5  # VAC is off: uniform, no correlation
    assert summary["sampled_episodes"] == result.sampled.tolist()
    # the near-static share, by run kind and per episode, with the idle-trim criterion
    from frameskip.idle import idle_of_change
    from frameskip.segments import Segments

    idle = summary["near_static"]
    segments = Segments.from_lengths(real_full.lengths, real_full.episodes)
    expected = idle_of_change(np.asarray(real_full.all_scores()["action_change"]), segments)
    assert idle["share"] == pytest.approx(expected.share)
    assert [r["head"] for r in idle["per_episode"]] == expected.head.tolist()
    assert len(idle["per_episode"]) == 8 and "95th percentile" in idle["criterion"]
    assert "near-static" in text and "head / tail / internal" in text


def test_episode_page_content(report):
    result, _ = report
    episode, page = next(iter(result.episode_pages.items()))
    text = page.read_text(encoding="utf-8")
    assert f"Episode {episode}" in text
    assert f"img/episode-{episode:06d}.png" in text
    assert 'href="index.html"' in text


@pytest.mark.slow
def test_without_the_dataset_tasks_are_unknown_and_failures_are_listed(memory_cache, tmp_path):
    from frameskip import Cache

    copy = tmp_path / "cache"
    shutil.copytree(memory_cache.path, copy, copy_function=shutil.copyfile)  # writable
    file = copy / memory_cache.generation / "manifest.json"
    manifest = json.loads(file.read_text())
    manifest["failures"] = [
        {"episode": 2, "camera": "observation.images.front", "reason": "video <missing>"}
    ]
    file.write_text(json.dumps(manifest))
    result = build_report(Cache.load(copy), tmp_path / "site", episodes=2, dpi=50)
    text = " ".join(result.index.read_text(encoding="utf-8").split())
    assert "Tasks unknown" in text
    assert "1 episode(s) failed" in text
    assert "video &lt;missing&gt;" in text  # autoescaped
    assert len(result.episode_pages) == 2
    assert_offline(result.index)


@pytest.mark.slow
def test_all_and_no_episode_pages(memory_cache, tmp_path):
    every = build_report(memory_cache, tmp_path / "all", episodes=None, dpi=40)
    assert len(every.episode_pages) == memory_cache.episodes.size
    none = build_report(memory_cache, tmp_path / "none", episodes=0, dpi=40)
    assert none.episode_pages == {} and none.index.is_file()


# -- headless Chromium ----------------------------------------------------------------------------


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


@pytest.fixture(scope="module")
def chromium():
    path = _chromium()
    if path is None:
        pytest.skip("Chromium is not installed (`make system-deps` installs it)")
    return path


CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-dev-shm-usage",  # a small /dev/shm (containers) makes renderers crash or hang
    "--disable-quic",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-extensions",
    "--disable-sync",
    "--disable-breakpad",
    "--disable-crash-reporter",
    "--password-store=basic",
    "--mute-audio",
    "--hide-scrollbars",
)
ATTEMPT_S = 300
"""Seconds one headless Chromium run may take: a render takes seconds on an idle machine,
minutes on one whose cores are all busy; a run that hangs is killed and tried once more."""


def screenshot(chromium: str, page: Path, out: Path, size=(1200, 2000), attempts: int = 2):
    """Render ``page`` with headless Chromium into the PNG ``out`` (``size`` = width, height).

    Each attempt runs in its own process group with its own profile folder: when the run
    ends (or is killed after :data:`ATTEMPT_S`), the whole group -- the browser's renderer
    and utility children included -- is killed before the folder is removed, so no child
    still writes into a folder being deleted.
    """
    failures = []
    for attempt in range(1, attempts + 1):
        out.unlink(missing_ok=True)
        profile = Path(tempfile.mkdtemp(prefix="frameskip-chromium-"))
        log = profile.with_name(profile.name + ".log")
        cmd = [
            chromium,
            *CHROMIUM_FLAGS,
            f"--user-data-dir={profile}",
            f"--screenshot={out}",
            f"--window-size={size[0]},{size[1]}",
            page.resolve().as_uri(),
        ]
        try:
            with open(log, "wb") as stderr:
                proc = subprocess.Popen(
                    cmd, stdout=subprocess.DEVNULL, stderr=stderr, start_new_session=True
                )
                try:
                    proc.wait(timeout=ATTEMPT_S)
                    outcome = f"exit code {proc.returncode}"
                except subprocess.TimeoutExpired:
                    outcome = f"still running after {ATTEMPT_S} s, killed"
                finally:
                    _kill_group(proc)
            if out.is_file() and out.stat().st_size > 0:
                return
            tail = log.read_bytes()[-1500:].decode("utf-8", "replace")
            failures.append(f"attempt {attempt}: no screenshot ({outcome}): {tail}")
        finally:
            _remove_tree(profile)
            log.unlink(missing_ok=True)
    pytest.fail(f"headless Chromium rendered no {out.name} for {page}:\n" + "\n".join(failures))


def _kill_group(proc: subprocess.Popen) -> None:
    """Kill every process left in ``proc``'s process group (it leads its own session)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass  # the group is gone: every process of it has exited
    proc.wait()


def _remove_tree(path: Path, tries: int = 10) -> None:
    """Remove ``path``; an exiting process may still be closing files in it, so retry a few
    times before leaving what remains (the system's temporary folder, not the report's)."""
    for _ in range(tries):
        try:
            shutil.rmtree(path)
            return
        except FileNotFoundError:
            return
        except OSError:
            time.sleep(0.5)
    shutil.rmtree(path, ignore_errors=True)


def test_report_renders_in_headless_chromium(report, chromium, tmp_path):
    from PIL import Image

    result, _ = report
    shot = tmp_path / "index.png"
    screenshot(chromium, result.index, shot)
    image = np.asarray(Image.open(shot).convert("RGB"), dtype=np.float64)
    assert image.shape[:2] == (2000, 1200)
    assert image.std() > 20  # not blank
    dark = (image.mean(axis=2) < 100).mean()
    assert dark > 0.01  # text, the header bar and the plots are drawn
    # the summary plots are drawn: many distinct colours, not only text on white
    colours = np.unique((image[::4, ::4] // 16).reshape(-1, 3), axis=0)
    assert colours.shape[0] > 50

    page = next(iter(result.episode_pages.values()))
    shot = tmp_path / "episode.png"
    screenshot(chromium, page, shot, size=(1200, 900))
    image = np.asarray(Image.open(shot).convert("RGB"), dtype=np.float64)
    assert image.std() > 20
