"""LeRobot repo ids: resolved where LeRobot keeps datasets, fetched through LeRobot's own
download path, refused in one line offline."""

from __future__ import annotations

import http.server
import shutil
import socket
import sys
import threading
import uuid
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner

from frameskip import Cache
from frameskip.cli import main
from frameskip.sources import (
    DatasetNotFoundError,
    DatasetOrigin,
    is_repo_id,
    lerobot_home,
    open_source,
    resolve_dataset,
)
from frameskip.sources.hub import check_fetchable, resolve_recorded
from frameskip.testing import write_lerobot_v30_dataset


def _repo_id(namespace: str = "local") -> str:
    """A repo id no other test uses (every test shares the session's HF_LEROBOT_HOME)."""
    return f"{namespace}/ds_{uuid.uuid4().hex[:10]}"


@pytest.fixture
def home_dataset(pick_place):
    """A LeRobot v3.0 dataset under HF_LEROBOT_HOME/<repo id> (pyarrow layout, no video)."""
    repo_id = _repo_id()
    root = write_lerobot_v30_dataset(lerobot_home() / repo_id, pick_place, episodes_per_file=3)
    yield repo_id, Path(root)
    shutil.rmtree(root, ignore_errors=True)


def test_is_repo_id_follows_the_hubs_rules():
    hub = pytest.importorskip("huggingface_hub.utils")
    names = [
        "lerobot/pusht",
        "local/mwdemo",
        "Org-1/data_set.v2",
        "a/b",
        "pusht",
        "a/b/c",
        "/abs/path",
        "./x/y",
        "x/-bad",
        "x/bad.",
        "x--y/z",
        "x/y..z",
        "x/y.git",
        "x/" + "n" * 97,
        "demo-data/pick-place",
        "sp ace/x",
    ]
    for name in names:
        try:
            hub.validate_repo_id(name)
            valid = "/" in name  # LeRobot's datasets are namespaced
        except hub.HFValidationError:
            valid = False
        assert is_repo_id(name) == valid, name


def test_lerobot_home_is_lerobots_constant(monkeypatch):
    constants = pytest.importorskip("lerobot.utils.constants")
    assert lerobot_home() == Path(constants.HF_LEROBOT_HOME)
    monkeypatch.delitem(sys.modules, "lerobot.utils.constants")  # the rule, not the module
    assert lerobot_home() == Path(constants.HF_LEROBOT_HOME)


def test_a_repo_id_opens_the_dataset_under_hf_lerobot_home(home_dataset, tmp_path):
    repo_id, root = home_dataset
    source = open_source(repo_id)
    assert Path(source.root) == root and source.format == "lerobot-v3.0"
    assert source.origin == DatasetOrigin(repo_id, None, None)
    cache = Cache.build(source, ratios=[0.2], out=tmp_path / "c")
    recorded = cache.manifest["dataset"]
    assert recorded["repo_id"] == repo_id and recorded["revision"] is None
    assert recorded["root"] == str(root.resolve()) and recorded["requested_root"] is None
    assert recorded["subset"] is False
    same = Cache.build(str(root), ratios=[0.2], out=tmp_path / "c")  # the path: same data
    assert same.generation == cache.generation


def test_root_names_the_folder_of_a_repo_id(pick_place, tmp_path):
    root = write_lerobot_v30_dataset(tmp_path / "elsewhere", pick_place)
    resolved = resolve_dataset("someone/data", root=root, revision="v3.0")
    assert resolved.path == Path(root)
    assert resolved.origin == DatasetOrigin("someone/data", "v3.0", Path(root))
    with pytest.raises(ValueError, match="'not a repo id' is not one"):
        resolve_dataset("not a repo id", root=root)


def test_an_existing_path_stays_a_path_and_a_name_that_is_both_is_said(
    home_dataset, pick_place, tmp_path, monkeypatch
):
    repo_id, home_root = home_dataset
    monkeypatch.chdir(tmp_path)
    local = write_lerobot_v30_dataset(tmp_path / repo_id, pick_place[:3])  # ./local/ds_...
    resolved = resolve_dataset(repo_id)
    assert resolved.path == Path(repo_id) and resolved.origin is None
    assert f"{repo_id!r} is both a path here and a LeRobot repo id ({home_root})" in resolved.note
    assert f"pass --root {home_root}" in resolved.note
    result = CliRunner().invoke(main, ["score", repo_id, "--ratios", "0.2", "--out", "c"])
    assert result.exit_code == 0, result.output
    assert "is both a path here and a LeRobot repo id" in result.output
    assert "3 episodes" in result.output  # the local copy, not the 8 episodes under the home
    assert open_source(repo_id).num_episodes == 3
    assert open_source(repo_id, root=home_root).num_episodes == 8  # --root: the repo id
    with pytest.raises(ValueError, match="--revision applies to a LeRobot repo id"):
        resolve_dataset(repo_id, revision="v3.0")
    assert Path(local).is_dir()
    # A path that is no repo id and does not exist: the usual "does not exist".
    with pytest.raises(DatasetNotFoundError, match="nothing/here/at/all does not exist"):
        open_source("nothing/here/at/all")


def test_score_and_info_take_a_repo_id(home_dataset, tmp_path, monkeypatch):
    monkeypatch.setenv("FRAMESKIP_CACHE_DIR", str(tmp_path / "user-cache"))
    repo_id, root = home_dataset
    out = tmp_path / "c"
    result = CliRunner().invoke(main, ["score", repo_id, "--ratios", "0.2", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert repo_id in result.output and "8 episodes" in result.output
    info = CliRunner().invoke(main, ["info", str(out)])
    assert info.exit_code == 0 and f"dataset: {repo_id} at {root.resolve()}\n" in info.output
    described = CliRunner().invoke(main, ["info", repo_id])
    assert described.exit_code == 0, described.output
    assert f"dataset {repo_id} (lerobot-v3.0) at {root}" in described.output
    assert "8 episodes" in described.output and "no cache at the default location" in (
        described.output
    )
    scored = CliRunner().invoke(main, ["score", repo_id, "--ratios", "0.2"])  # default place
    assert scored.exit_code == 0, scored.output
    described = CliRunner().invoke(main, ["info", repo_id])
    assert "caches at the default location" in described.output
    assert "preset full, 8 episodes, ratios 0.2,1" in described.output


@pytest.mark.parametrize(
    "extra", [[], ["--revision", "main"], ["--root", "{tmp}/explicit", "--revision", "main"]]
)
def test_offline_a_missing_repo_id_is_one_line(tmp_path, extra):
    pytest.importorskip("lerobot")
    repo_id = _repo_id(f"nobody{uuid.uuid4().hex[:6]}")
    args = ["score", repo_id, *[a.format(tmp=tmp_path) for a in extra]]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit), result.output
    assert result.output.startswith("Error: ") and result.output.count("\n") == 1
    looked = tmp_path / "explicit" if "--root" in extra else lerobot_home() / repo_id
    assert f"LeRobot dataset {repo_id} is not on disk at {looked}" in result.output
    assert "the Hugging Face Hub is offline (HF_HUB_OFFLINE=1)" in result.output
    assert "Traceback" not in result.output
    # The attempt leaves no folder behind (LeRobot creates the root before downloading).
    assert not looked.exists() and not (lerobot_home() / repo_id.split("/")[0]).exists()


def test_an_incomplete_dataset_goes_through_lerobots_download_path(lerobot_v30_real):
    pytest.importorskip("lerobot")
    repo_id = _repo_id()
    root = lerobot_home() / repo_id
    shutil.copytree(lerobot_v30_real, root, ignore=shutil.ignore_patterns("data"))
    try:
        assert resolve_dataset(repo_id, need="meta").path == root  # meta/ is all there
        with pytest.raises(DatasetNotFoundError) as err:  # its data files are not
            resolve_dataset(repo_id)
        message = str(err.value)
        assert f"LeRobot dataset {repo_id} at {root} (HF_LEROBOT_HOME/{repo_id}) lacks data/" in (
            message
        )
        assert "cannot be fetched: the Hugging Face Hub is offline" in message
        # What is there stays: the metadata LeRobot read, nothing removed.
        assert (root / "meta" / "info.json").is_file()
        shutil.rmtree(root / "videos")
        assert resolve_dataset(repo_id, need="meta").path == root
        shutil.copytree(lerobot_v30_real / "data", root / "data")
        assert resolve_dataset(repo_id).path == root  # data: complete without videos
        with pytest.raises(DatasetNotFoundError, match="offline"):
            resolve_dataset(repo_id, need="videos")
    finally:
        shutil.rmtree(root, ignore_errors=True)


class FakeHub:
    """A stand-in for the Hugging Face Hub (the one component that cannot run here): serves
    one local dataset folder for ``snapshot_download`` and version tags for
    ``HfApi.list_repo_refs``, with huggingface_hub's own pattern filtering. Everything above
    it (LeRobotDatasetMetadata, get_safe_version, the resolution) is the real code."""

    def __init__(self, repo_id: str, folder: Path, tags=("v2.1", "v3.0")) -> None:
        self.repo_id, self.folder, self.tags = repo_id, Path(folder), tags
        self.calls: list[dict] = []

    def list_repo_refs(self, repo_id, repo_type=None, **kw):
        assert repo_id == self.repo_id and repo_type == "dataset"
        return SimpleNamespace(
            branches=[SimpleNamespace(name="main")],
            tags=[SimpleNamespace(name=t) for t in self.tags],
        )

    def snapshot_download(self, repo_id, *, repo_type, revision, **kw):
        from huggingface_hub.utils import filter_repo_objects

        assert repo_id == self.repo_id and repo_type == "dataset"
        self.calls.append({"revision": revision, **kw})
        if kw.get("local_dir") is not None:
            target = Path(kw["local_dir"])
        else:
            target = Path(kw["cache_dir"]) / f"datasets--{repo_id.replace('/', '--')}"
            target = target / "snapshots" / ("0123abcd" * 5)
        files = [p.relative_to(self.folder).as_posix() for p in self.folder.rglob("*")]
        wanted = filter_repo_objects(
            [f for f in files if (self.folder / f).is_file()],
            allow_patterns=kw.get("allow_patterns"),
            ignore_patterns=kw.get("ignore_patterns"),
        )
        for rel in wanted:
            (target / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(self.folder / rel, target / rel)
        return str(target)


@pytest.fixture
def fake_hub(lerobot_v30_real, monkeypatch):
    pytest.importorskip("lerobot")
    import huggingface_hub
    from lerobot.datasets import dataset_metadata

    hub = FakeHub(_repo_id(), lerobot_v30_real)
    monkeypatch.setattr(huggingface_hub.HfApi, "list_repo_refs", hub.list_repo_refs)
    monkeypatch.setattr(dataset_metadata, "snapshot_download", hub.snapshot_download)
    yield hub
    shutil.rmtree(lerobot_home() / "hub" / f"datasets--{hub.repo_id.replace('/', '--')}", True)


def test_a_missing_repo_id_is_fetched_as_lerobot_fetches_it(fake_hub, lerobot_v30_real, tmp_path):
    repo_id = fake_hub.repo_id
    resolved = resolve_dataset(repo_id)  # actions only: no videos downloaded
    snapshot = lerobot_home() / "hub" / f"datasets--{repo_id.replace('/', '--')}" / "snapshots"
    assert resolved.downloaded and resolved.path.parent == snapshot
    assert resolved.origin == DatasetOrigin(repo_id, "v3.0", None)  # the Hub's version tag
    assert [c.get("allow_patterns") for c in fake_hub.calls] == ["meta/", None]
    assert fake_hub.calls[1]["ignore_patterns"] == "videos/"
    assert not (resolved.path / "videos").exists()
    assert not (lerobot_home() / repo_id).exists()  # LeRobot's snapshot cache, not the home
    source = open_source(resolved)
    np.testing.assert_array_equal(
        source.read_actions().actions, open_source(lerobot_v30_real).read_actions().actions
    )
    cache = Cache.build(source, ratios=[0.2], out=tmp_path / "c")
    recorded = cache.manifest["dataset"]
    assert (recorded["repo_id"], recorded["revision"]) == (repo_id, "v3.0")
    # Reopening from the cache alone for thumbnails fetches the videos as well.
    again = resolve_recorded(recorded, need="videos")
    assert again.path == resolved.path and (again.path / "videos").is_dir()
    assert fake_hub.calls[-1]["ignore_patterns"] is None
    # With --root the files are materialised there (LeRobot's local_dir download).
    mine = tmp_path / "mine"
    explicit = resolve_dataset(repo_id, root=mine, revision="v3.0")
    assert explicit.path == mine and (mine / "meta" / "info.json").is_file()
    assert explicit.origin == DatasetOrigin(repo_id, "v3.0", mine)
    assert fake_hub.calls[-1]["local_dir"] == mine


def test_a_failed_download_names_the_reason(fake_hub, monkeypatch):
    import huggingface_hub
    from huggingface_hub import constants

    def refused(*args, **kw):
        raise RuntimeError("connection reset by peer")

    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", False)
    monkeypatch.setattr(huggingface_hub.HfApi, "list_repo_refs", refused)
    with pytest.raises(DatasetNotFoundError) as err:
        resolve_dataset(fake_hub.repo_id)
    assert "downloading it failed: RuntimeError: connection reset by peer" in str(err.value)


class _NoSuchRepo(http.server.BaseHTTPRequestHandler):
    """Answers every request as the Hub answers for a repo it does not have."""

    def do_GET(self):  # noqa: N802 - the handler's protocol
        body = b'{"error": "Repository not found"}'
        self.send_response(404)
        self.send_header("X-Error-Code", "RepoNotFound")
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args):
        pass


@pytest.fixture
def online(monkeypatch):
    """huggingface_hub online, pointed at ENDPOINT (set by the test)."""
    constants = pytest.importorskip("huggingface_hub.constants")
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", False)
    return lambda endpoint: monkeypatch.setattr(constants, "ENDPOINT", endpoint)


def test_a_name_the_hub_does_not_know_is_refused_as_such(online):
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _NoSuchRepo)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        online(f"http://127.0.0.1:{server.server_address[1]}")
        repo_id = _repo_id("lerobot")
        with pytest.raises(DatasetNotFoundError) as err:
            resolve_dataset(repo_id)
        assert str(err.value) == (
            f"LeRobot dataset {repo_id} is not on disk at {lerobot_home() / repo_id} "
            f"(HF_LEROBOT_HOME/{repo_id}) and cannot be fetched: the Hub has no dataset "
            f"{repo_id} (check the name; a private dataset needs a token: hf auth login)"
        )
        with pytest.raises(DatasetNotFoundError, match="the Hub has no dataset"):
            check_fetchable(repo_id, need="videos")
    finally:
        server.shutdown()
    assert not (lerobot_home() / repo_id).exists()


def test_an_unreachable_hub_is_said(online):
    with socket.socket() as closed:  # a port nothing listens on
        closed.bind(("127.0.0.1", 0))
        port = closed.getsockname()[1]
    online(f"http://127.0.0.1:{port}")
    with pytest.raises(DatasetNotFoundError) as err:
        check_fetchable(_repo_id())
    assert "cannot be fetched: the Hugging Face Hub cannot be reached (ConnectError: " in str(
        err.value
    )


def test_a_dataset_on_disk_or_in_lerobots_hub_cache_needs_no_hub(home_dataset, pick_place):
    repo_id, root = home_dataset
    check_fetchable(repo_id)  # offline: on disk
    shutil.rmtree(root / "data")
    check_fetchable(repo_id, need="meta")
    with pytest.raises(DatasetNotFoundError, match=r"lacks data/.* the Hugging Face Hub is off"):
        check_fetchable(repo_id)
    other = _repo_id()
    snapshot = lerobot_home() / "hub" / f"datasets--{other.replace('/', '--')}" / "snapshots"
    write_lerobot_v30_dataset(snapshot / "abc123", pick_place)
    try:
        check_fetchable(other)  # LeRobot serves its snapshot offline
    finally:
        shutil.rmtree(snapshot.parent)
