"""Optional dependencies: the one-line message of a missing extra, and every command of an
installation without the extras (their modules blocked in a subprocess)."""

import subprocess
import sys
from pathlib import Path

import pytest

from frameskip.extras import EXTRA_OF, MissingExtra, absent, missing_all, missing_extra, require
from frameskip.testing.environment import without_modules_env


def test_require_imports_an_installed_module():
    assert require("json", "data", "anything").dumps([1]) == "[1]"


def test_a_missing_module_names_the_extra_and_the_purpose():
    expected = r"reading X needs nopkg: pip install 'frameskip\[rlds\]'"
    with pytest.raises(ImportError, match=expected):
        require("nopkg.sub", "rlds", "reading X")


def test_a_missing_core_dependency_names_the_package():
    with pytest.raises(MissingExtra) as err:
        require("nopkg", None, "reading Y")
    assert str(err.value) == "reading Y needs nopkg: pip install nopkg (a frameskip dependency)"
    assert err.value.name == "nopkg" and err.value.extra is None


def test_an_import_error_of_an_optional_module_becomes_one_line():
    err = ModuleNotFoundError("No module named 'torch'", name="torch.distributed")
    missing = missing_extra(err, "`frameskip score`")
    assert str(missing) == "`frameskip score` needs torch: pip install 'frameskip[torch]'"
    assert missing.extra == "torch" and missing.name == "torch"
    pil = missing_extra(ModuleNotFoundError(name="PIL"), "decoding")
    assert str(pil) == "decoding needs PIL: pip install 'frameskip[vac]'"
    assert missing_extra(pil, "other purpose") is pil


def test_an_installed_optional_module_that_fails_to_import_is_named_as_such():
    err = ImportError("cannot import name 'X' from\n 'lerobot.datasets'", name="lerobot.datasets")
    assert str(missing_extra(err, "`frameskip materialize`")) == (
        "`frameskip materialize` needs lerobot (installed, but cannot import name 'X' from "
        "'lerobot.datasets'): pip install 'frameskip[lerobot]'"
    )


def test_a_missing_extra_survives_pickling():
    import pickle

    err = MissingExtra("torch", "training", broken="cannot import name 'x'")
    again = pickle.loads(pickle.dumps(err))
    assert type(again) is MissingExtra and str(again) == str(err)
    assert (again.name, again.extra, again.purpose) == ("torch", "torch", "training")


def test_every_missing_package_is_named_in_one_line(monkeypatch):
    assert absent(["json", "h5py"]) == [] and missing_all(["json", "h5py"], "x") is None
    monkeypatch.setitem(sys.modules, "h5py", None)  # as uninstalled: find_spec gives None
    monkeypatch.setitem(sys.modules, "jinja2", None)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    assert absent(["json", "h5py", "jinja2"]) == ["h5py", "jinja2"]
    assert missing_all(["matplotlib", "h5py", "jinja2"], "`frameskip demo`") == (
        "`frameskip demo` needs matplotlib, h5py, jinja2: pip install 'frameskip[report,data]'"
    )


def test_other_errors_are_not_missing_extras():
    assert missing_extra(ModuleNotFoundError(name="no_such_thing"), "x") is None
    assert missing_extra(ImportError("no name"), "x") is None
    assert missing_extra(ValueError("torch"), "x") is None


# --------------------------------------------------------------- an install without extras

OPTIONAL = sorted(m for m, extra in EXTRA_OF.items() if extra is not None)
HARNESS = ["frameskip_metaworld", "metaworld", "mujoco"]
BIN = Path(sys.executable).parent


@pytest.fixture(scope="session")
def bare_env(tmp_path_factory):
    """A subprocess environment with every extra's modules (and the harness) uninstalled."""
    return without_modules_env(tmp_path_factory.mktemp("bare"), OPTIONAL + HARNESS)


@pytest.fixture(scope="session")
def bare_inputs(tmp_path_factory, lerobot_v30, lerobot_v30_real, robomimic_hdf5):
    """Paths the commands take: datasets of every format, two caches of a video dataset."""
    from frameskip import Cache, preset

    tmp = tmp_path_factory.mktemp("inputs")
    rlds = tmp / "rlds"  # a TFDS builder directory: opening it needs tensorflow_datasets
    rlds.mkdir()
    (rlds / "dataset_info.json").write_text("{}")
    (rlds / "features.json").write_text("{}")
    real = lerobot_v30_real
    full = Cache.build(real, ratios=[0.2], out=tmp / "cache-full").path
    avi = Cache.build(real, ratios=[0.2], out=tmp / "cache-avi", config=preset("avi")).path
    return {
        "v30": str(lerobot_v30),
        "real": str(real),
        "hdf5": str(robomimic_hdf5),
        "rlds": str(rlds),
        "cache": str(full),
        "cache2": str(avi),
        "tmp": str(tmp),
    }


def run(command: str, inputs: dict, env: dict, **more_env: str) -> subprocess.CompletedProcess:
    words = command.format(**inputs).split()
    program = {"python": [sys.executable]}.get(words[0], [str(BIN / words[0])])
    return subprocess.run(
        program + words[1:],
        capture_output=True,
        text=True,
        timeout=300,
        env={**env, **more_env},
    )


NEEDS = [
    (
        "frameskip score {hdf5} --out {tmp}/c-hdf5",
        "reading HDF5 datasets needs h5py: pip install 'frameskip[data]'",
    ),
    (
        "frameskip score {rlds}",
        "reading RLDS datasets needs tensorflow_datasets: pip install 'frameskip[rlds]'",
    ),
    (
        "frameskip score {real} --vac dinov2 --out {tmp}/c-dino",
        "the dinov2 VAC encoder needs torch: pip install 'frameskip[vac]'",
    ),
    (
        "frameskip score {real} --vac pixels --out {tmp}/c-pixels",
        "decoding video frames needs av: pip install 'frameskip[vac]'",
    ),
    (
        "frameskip materialize {cache} --ratio 0.2",
        "`frameskip materialize` needs lerobot: pip install 'frameskip[lerobot]'",
    ),
    (
        "frameskip inspect {cache} -e 0 --out {tmp}/x.png",
        "`frameskip inspect` needs matplotlib: pip install 'frameskip[report]'",
    ),
    (  # the extra before the missing --out and --episode
        "frameskip inspect {cache}",
        "`frameskip inspect` needs matplotlib: pip install 'frameskip[report]'",
    ),
    (
        "frameskip report {cache} --out {tmp}/report",
        "`frameskip report` needs matplotlib, jinja2: pip install 'frameskip[report]'",
    ),
    (
        "frameskip report {cache}",
        "`frameskip report` needs matplotlib, jinja2: pip install 'frameskip[report]'",
    ),
    (
        "frameskip compare {cache} {cache2} --plot {tmp}/compare.png",
        "`frameskip compare --plot` needs matplotlib: pip install 'frameskip[report]'",
    ),
    (  # every package at once, and the harness, which pip cannot bring
        "frameskip demo",
        "`frameskip demo --source metaworld` needs lerobot, matplotlib, jinja2, av: pip install "
        "'frameskip[lerobot,report,vac]'; and the Meta-World harness, a separate install from "
        "a FrameSkip source checkout: pip install -e benchmarks/metaworld; or use --source "
        "arrays (nothing to install)",
    ),
    (
        "frameskip demo --source pick-place --vac dinov2 --out {tmp}/demo",
        "`frameskip demo --source pick-place` needs lerobot, matplotlib, jinja2, av, torch, "
        "transformers: pip install 'frameskip[lerobot,report,vac]'; or use --source arrays",
    ),
    (
        "frameskip bench run --config smoke",
        "`frameskip bench` needs the Meta-World harness, which is not on PyPI: from a "
        "FrameSkip source checkout, run `pip install -e benchmarks/metaworld`",
    ),
    (
        "frameskip-lerobot-train --frameskip.cache={cache} --policy.type=act",
        "`frameskip-lerobot-train` needs lerobot: pip install 'frameskip[lerobot]'",
    ),
    (
        "python -m frameskip report {cache} --out {tmp}/report",
        "`python -m frameskip report` needs matplotlib, jinja2: pip install 'frameskip[report]'",
    ),
]


@pytest.mark.integration
@pytest.mark.parametrize("command, message", NEEDS, ids=[c for c, _ in NEEDS])
def test_a_command_without_its_extra_prints_one_line(command, message, bare_env, bare_inputs):
    done = run(command, bare_inputs, bare_env)
    assert done.returncode == 2, done.stderr
    assert done.stdout == ""  # nothing before the error, not even a blank line
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"Error: {message}"), done.stderr


@pytest.mark.integration
def test_a_repo_id_that_is_not_on_disk_is_said_first(bare_env, bare_inputs, tmp_path):
    done = run(
        "frameskip score lerobot/pushtt", bare_inputs, bare_env, HF_LEROBOT_HOME=str(tmp_path)
    )
    assert done.returncode == 1 and done.stdout == ""
    assert done.stderr == (
        f"Error: LeRobot dataset lerobot/pushtt is not on disk at {tmp_path}/lerobot/pushtt "
        "(HF_LEROBOT_HOME/lerobot/pushtt): check the name (or give the dataset's folder as a "
        "path); fetching it from the Hub needs lerobot: pip install 'frameskip[lerobot]'\n"
    )


@pytest.mark.integration
def test_the_distributed_build_without_torch_prints_one_line(bare_env, bare_inputs):
    done = run("frameskip score {v30} --out {tmp}/c-ddp", bare_inputs, bare_env, WORLD_SIZE="2")
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr == "Error: `frameskip score` needs torch: pip install 'frameskip[torch]'\n"


WORKS = [
    "frameskip score {v30} --ratios 0.2,0.5 --out {tmp}/c-bare",
    "frameskip score {real} --out {tmp}/c-bare-real",
    "frameskip info {cache}",
    "frameskip verify {cache}",
    "frameskip annotate {v30} --fraction 0.5 --out {tmp}/stages.yaml",
    "frameskip compare {cache} {cache2}",
    "frameskip demo --source arrays --demos 4",
    "frameskip --help",
]


@pytest.mark.integration
@pytest.mark.parametrize("command", WORKS)
def test_the_core_works_without_any_extra(command, bare_env, bare_inputs):
    done = run(command, bare_inputs, bare_env)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.integration
def test_the_bare_install_scores_a_lerobot_dataset(bare_env, bare_inputs, lerobot_v30):
    from frameskip import Cache

    done = run("frameskip score {v30} --ratios 0.2 --out {tmp}/c-main", bare_inputs, bare_env)
    assert done.returncode == 0, done.stderr
    assert "failures: 0" in done.stdout
    bare = Cache.load(Path(bare_inputs["tmp"]) / "c-main")
    here = Cache.build(lerobot_v30, ratios=[0.2], out=Path(bare_inputs["tmp"]) / "c-here")
    assert (bare.retained_global(0.2)[0] == here.retained_global(0.2)[0]).all()


@pytest.mark.integration
def test_a_missing_core_dependency_is_one_line_too(tmp_path, bare_inputs):
    env = without_modules_env(tmp_path / "no-pyarrow", ["pyarrow"])
    done = run("frameskip score {v30}", bare_inputs, env)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr == (
        "Error: reading LeRobot datasets needs pyarrow: pip install pyarrow "
        "(a frameskip dependency)\n"
    )


@pytest.mark.integration
def test_import_frameskip_loads_no_optional_dependency():
    code = (
        "import sys, frameskip, frameskip.cli, frameskip.sources, frameskip.cache; "
        f"print(sorted(m for m in {[*EXTRA_OF, 'sklearn', 'scipy']!r} if m in sys.modules))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


@pytest.mark.integration
def test_the_training_names_say_which_extra_brings_torch(bare_env):
    code = "import frameskip; frameskip.FrameSkipDataset"
    done = subprocess.run(
        [sys.executable, "-c", code], env=bare_env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 1
    assert done.stderr.splitlines()[-1] == (
        "frameskip.extras.MissingExtra: frameskip.training.FrameSkipDataset needs torch: "
        "pip install 'frameskip[torch]'"
    )
