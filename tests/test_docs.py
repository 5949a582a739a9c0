"""The documentation site's sources: mkdocs.yml's nav, the pages, the griffe extension.

The build itself (`mkdocs build --strict`: links, anchors, references, docstrings) runs in
`make docs`, which `make test` runs; the command lines of the pages' bash blocks are checked
by tests/test_readme.py.
"""

import importlib.util
import re
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def nav_files(nav) -> list[str]:
    """Every page file the nav names, in order."""
    files: list[str] = []
    for entry in nav:
        value = next(iter(entry.values())) if isinstance(entry, dict) else entry
        files += nav_files(value) if isinstance(value, list) else [value]
    return files


def test_every_page_is_in_the_nav_and_has_a_title():
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))
    assert config["docs_dir"] == "docs" and config["strict"] is True
    listed = nav_files(config["nav"])
    assert len(listed) == len(set(listed))
    pages = sorted(p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md"))
    assert sorted(listed) == pages
    for page in pages:
        first = (DOCS / page).read_text(encoding="utf-8").splitlines()[0]
        assert first.startswith("# "), f"docs/{page} does not start with a '# Title' line"
    for name in ("index.md", "getting-started.md", "method.md", "results.md"):
        assert name in listed
    assert {f"reference/{m}.md" for m in ("frameskip", "config", "cache", "training")} <= set(
        listed
    )


def load_roles():
    spec = importlib.util.spec_from_file_location("sphinx_roles", DOCS / "hooks/sphinx_roles.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_sphinx_roles_become_inline_code():
    roles = load_roles()
    text = (
        "Use :class:`Cache` or :func:`~frameskip.prune` (:py:meth:`.load`);\n"
        "the layout::\n\n    a b\n\n``code`` and a time 10:30 stay."
    )
    assert roles.to_markdown(text) == (
        "Use `Cache` or `prune` (`load`);\nthe layout:\n\n    a b\n\n"
        "``code`` and a time 10:30 stay."
    )


# Display names the extras tables use where they differ from the distribution's name.
SHOWN_AS = {"tensorflow-cpu": "tensorflow", "av": "pyav", "mkdocs-material": "material"}


def _squash(text: str) -> str:
    return re.sub(r"[-_\s]", "", text.lower())


def extras_table(text: str) -> dict[str, str]:
    """The ``| extra | brings | ... |`` table of a page: extra name ('' for the bare
    install's ``(none)`` row) -> its "brings" cell."""
    rows: dict[str, str] = {}
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| extra | brings |"))
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        first, brings = (cell.strip() for cell in line.strip("|").split("|")[:2])
        for name in re.findall(r"`([\w-]+)`", first) or [""]:
            rows[name] = brings
    return rows


@pytest.mark.parametrize("page", ["README.md", "docs/getting-started.md"])
def test_the_extras_table_names_what_each_extra_installs(page):
    tomllib = pytest.importorskip("tomllib")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    wanted = {"": project["dependencies"], **project["optional-dependencies"]}
    table = extras_table((ROOT / page).read_text(encoding="utf-8"))
    assert sorted(table) == sorted(wanted), f"{page}: the table's extras differ from pyproject"
    for extra, requirements in wanted.items():
        for requirement in requirements:
            name = re.match(r"[A-Za-z0-9._-]+", requirement).group(0).lower()
            shown = SHOWN_AS.get(name, name)
            assert _squash(shown) in _squash(table[extra]), (
                f"{page}: the {extra or '(none)'} row does not name {name} ({requirement})"
            )
