"""Every usage line in the bash blocks of the README and of the documentation pages
(``docs/**/*.md``) names a real command and real options.

A usage line starts with ``frameskip`` or ``frameskip-lerobot-train``, or a path to one such
as ``.venv/bin/frameskip`` (continuation lines are
indented or follow a trailing backslash; ``# ...`` comments are dropped). The words after
``frameskip`` that name subcommands are walked down the click groups; every ``--option``
on the line must then be accepted by that command, and a value written for a
``click.Choice`` option (``--preset full``, ``--tpi gaussian|gmm``) must be one of its choices.
"""

from __future__ import annotations

import dataclasses
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import click
import pytest

from frameskip.cli import main
from frameskip.testing import SMALL_ACT

README = Path(__file__).resolve().parents[1] / "README.md"
DOCS = README.parent / "docs"
PROGRAMS = ("frameskip", "frameskip-lerobot-train")
_OPTION = re.compile(r"(?<![\w-])(--[A-Za-z][\w.-]*)(?:[= ]([^\s\[\]]+))?")


def usage_lines(text: str) -> list[str]:
    """The usage lines of the ``bash`` blocks, continuation lines joined."""
    lines: list[str] = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        current: str | None = None
        for raw in block.splitlines():
            line = re.sub(r"\s+#\s.*$", "", raw).rstrip()
            continued = current is not None and (raw[:1].isspace() or current.endswith("\\"))
            if continued:
                current = current.rstrip("\\").rstrip() + " " + line.strip()
                continue
            if current is not None:
                lines.append(current)
                current = None
            first, _, rest = line.partition(" ")
            program = first.rsplit("/", 1)[-1]  # .venv/bin/frameskip is frameskip
            if program in PROGRAMS:
                current = f"{program} {rest}".rstrip()
        if current is not None:
            lines.append(current)
    return lines


LINES = usage_lines(README.read_text(encoding="utf-8"))
DOC_LINES = [
    (page.relative_to(DOCS).as_posix(), line)
    for page in sorted(DOCS.rglob("*.md"))
    for line in usage_lines(page.read_text(encoding="utf-8"))
]


def resolve(words: list[str]) -> tuple[click.Command, list[str]]:
    """The command a line runs and the path of names to it (``frameskip bench run``)."""
    command: click.Command = main
    path = ["frameskip"]
    for word in words:
        if not isinstance(command, click.Group) or word.startswith("-"):
            break
        sub = command.get_command(click.Context(command), word)
        if sub is None:
            if word.isupper() or not word.isalpha():
                break  # a placeholder such as DATASET or a path
            raise AssertionError(f"`{' '.join(path)}` has no subcommand {word!r}")
        command, path = sub, [*path, word]
    assert not isinstance(command, click.Group), f"`{' '.join(path)}` needs a subcommand"
    return command, path


def check_frameskip_line(line: str) -> None:
    command, path = resolve(line.split()[1:])
    params = {opt: p for p in command.params for opt in (*p.opts, *p.secondary_opts)}
    ctx = click.Context(command)
    passes_through = bool(command.context_settings.get("ignore_unknown_options"))
    for name, value in _OPTION.findall(line):
        if name == "--help" or (passes_through and ("." in name or "_" in name)):
            continue  # LeRobot's own options (--policy.path, --batch_size) are passed on
        assert name in params, f"`{' '.join(path)}` has no option {name}; it has " + ", ".join(
            sorted(o for o in params if o.startswith("--"))
        )
        param = params[name]
        if not value or value.isupper() or value.startswith(("$", "-")) or "..." in value:
            continue  # no value, or a placeholder
        if isinstance(param.type, click.Choice):
            for choice in value.split("|"):
                assert choice in param.type.choices, (
                    f"`{' '.join(path)} {name}`: {choice!r} is not one of {param.type.choices}"
                )
        elif not getattr(param, "is_flag", False):
            try:
                param.type_cast_value(ctx, [value] if param.multiple else value)
            except click.BadParameter as err:
                raise AssertionError(f"`{' '.join(path)} {name} {value}`: {err}") from None


def check_lerobot_train_line(line: str) -> None:
    from frameskip.training import lerobot_train

    ours, rest = lerobot_train.split_argv(line.split()[1:])
    probe = [f"--frameskip.{k}={v}" for k, v in ours.items()] + ["--frameskip.zz_probe=1"]
    with pytest.raises(SystemExit) as err:
        lerobot_train.main(probe)
    assert "unknown flags ['zz_probe']" in str(err.value), (
        f"the README lists a --frameskip flag the script refuses: {err.value}"
    )
    train = pytest.importorskip("lerobot.configs.train")
    fields = {f.name for f in dataclasses.fields(train.TrainPipelineConfig)}
    for arg in rest:
        if arg.startswith("--"):
            top = arg[2:].split("=", 1)[0].split(".", 1)[0]
            assert top in fields, f"lerobot-train has no option --{top}"


def _marked(line: str, page: str | None = None):
    values = (line,) if page is None else (page, line)
    if line.startswith("frameskip-lerobot-train"):  # imports torch and lerobot
        return pytest.param(*values, marks=pytest.mark.integration)
    return pytest.param(*values)


def test_the_readme_has_usage_lines():
    programs = {line.split()[0] for line in LINES}
    assert programs == set(PROGRAMS)
    commands = {" ".join(line.split()[:2]) for line in LINES if line.startswith("frameskip ")}
    assert {"frameskip score", "frameskip info", "frameskip annotate"} <= commands


@pytest.mark.parametrize("line", [_marked(line) for line in LINES])
def test_usage_line(line):
    if line.startswith("frameskip-lerobot-train"):
        check_lerobot_train_line(line)
    else:
        check_frameskip_line(line)


def test_the_docs_pages_have_usage_lines():
    pages = {page for page, _ in DOC_LINES}
    assert {"index.md", "getting-started.md"} <= pages


@pytest.mark.parametrize("page, line", [_marked(line, page) for page, line in DOC_LINES])
def test_docs_usage_line(page, line):
    if line.startswith("frameskip-lerobot-train"):
        check_lerobot_train_line(line)
    else:
        check_frameskip_line(line)


@pytest.mark.parametrize(
    "line, message",
    [
        ("frameskip score DATASET --no-such-option", "has no option --no-such-option"),
        ("frameskip nothing CACHE", "has no subcommand 'nothing'"),
        ("frameskip score DATASET --preset fancy", "'fancy' is not one of"),
        ("frameskip score DATASET --tpi gaussian|bayes", "'bayes' is not one of"),
        ("frameskip bench", "needs a subcommand"),
        ("frameskip info CACHE --threads 2", "has no option --threads"),
        ("frameskip score DATASET --threads many", "--threads many"),
    ],
)
def test_a_wrong_usage_line_is_caught(line, message):
    with pytest.raises(AssertionError, match=re.escape(message)):
        check_frameskip_line(line)


def test_continuation_lines_are_joined_and_comments_dropped():
    text = (
        "```bash\nframeskip score DATASET [--ratios 0.1]\n"
        "                        [--force]   # rebuild\n"
        "frameskip-lerobot-train --frameskip.cache=c/ \\\n    --policy.type=act\n"
        "make test\n.venv/bin/frameskip info CACHE\n"
        "```\n```python\nframeskip.score_trajectory(x)\n```\n"
    )
    assert usage_lines(text) == [
        "frameskip score DATASET [--ratios 0.1] [--force]",
        "frameskip-lerobot-train --frameskip.cache=c/ --policy.type=act",
        "frameskip info CACHE",
    ]


# -------------------------------------------------- the documented training lines, run

TRAINING_LINES = sorted(
    {line for line in LINES if line.startswith("frameskip-lerobot-train")}
    | {line for _, line in DOC_LINES if line.startswith("frameskip-lerobot-train")}
)
# Appended to each documented line (a flag given twice: LeRobot keeps the last): two steps
# of a small ACT on the CPU (the documented lines name ACT at its default size, ~20 s a step
# here). Nothing offline-specific is added: the lines themselves must run offline.
SHORT_RUN = [
    *SMALL_ACT,
    "--policy.device=cpu",
    "--steps=2",
    "--batch_size=2",
    "--num_workers=0",
    "--log_freq=1",
    "--save_checkpoint=false",
    "--wandb.enable=false",
]


def test_the_documented_training_lines_are_found():
    assert len(TRAINING_LINES) >= 4
    assert all("..." not in line for line in TRAINING_LINES)  # complete commands, not sketches


@pytest.fixture(scope="module")
def training_place(lerobot_v30_real, tmp_path_factory):
    """A working folder as the docs assume it, offline: the dataset under
    ``$HF_LEROBOT_HOME/lerobot/pusht`` (and at ``$DATASET_ROOT``), and ``my-cache`` written
    by ``frameskip score lerobot/pusht --out my-cache`` in it."""
    from frameskip.testing.environment import offline_hub_env

    base = tmp_path_factory.mktemp("documented")
    env = {**os.environ, **offline_hub_env(base / "hf"), "OMP_NUM_THREADS": "1"}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env['PATH']}"
    env["FRAMESKIP_CACHE_DIR"] = str(base / "caches")
    env["DATASET_ROOT"] = str(lerobot_v30_real)
    shutil.copytree(lerobot_v30_real, Path(env["HF_LEROBOT_HOME"]) / "lerobot" / "pusht")
    work = base / "work"
    work.mkdir()
    scored = subprocess.run(
        ["frameskip", "score", "lerobot/pusht", "--out", "my-cache"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert scored.returncode == 0, scored.stderr
    return work, env


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.parametrize("line", TRAINING_LINES)
def test_a_documented_training_line_runs_offline(line, training_place, tmp_path):
    """Each ``frameskip-lerobot-train`` line of the README and the docs, run by bash as
    written (offline, no torchvision download), trains two steps of a small ACT."""
    work, env = training_place
    extra = [*SHORT_RUN, f"--output_dir={tmp_path / 'out'}"]
    command = f"{line} {' '.join(shlex.quote(a) for a in extra)}"
    run = subprocess.run(
        ["bash", "-c", command],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert "End of training" in run.stdout + run.stderr
    assert "download.pytorch.org" not in run.stdout + run.stderr
