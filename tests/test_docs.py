"""The documentation site's sources: mkdocs.yml's nav, the pages, the griffe extension.

The build itself (`mkdocs build --strict`: links, anchors, references, docstrings) runs in
`make docs`, which `make test` runs; the command lines of the pages' bash blocks are checked
by tests/test_readme.py.
"""

import html
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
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


# ------------------------------------------------------- the built site, laid out by Chromium

LAYOUT_PROBE = """<!doctype html><html><body>
<iframe id="page" src="PAGE" style="width:1280px;height:1600px;border:0"></iframe>
<script>
const frame = document.getElementById("page");
function check() {
  const d = frame.contentDocument, out = [];
  const column = d.querySelector(".md-content__inner").getBoundingClientRect();
  const start = (node) => node.textContent.trim().slice(0, 40);
  for (const code of d.querySelectorAll(".md-content pre > code")) {
    const box = code.getBoundingClientRect();
    if (box.right > column.right + 1) out.push("code past the column: " + start(code));
    const wraps = code.closest(".language-bash, .language-python, .language-yaml");
    if (wraps && code.scrollWidth > code.clientWidth + 1) out.push("code clipped: " + start(code));
    const nav = code.closest(".highlight").querySelector(".md-code__nav");
    const end = box.right - parseFloat(getComputedStyle(code).paddingRight);
    if (nav && end > nav.getBoundingClientRect().left + 1) out.push("copy on text: " + start(code));
  }
  for (const table of d.querySelectorAll(".md-content table")) {
    const right = table.getBoundingClientRect().right;
    if (table.scrollWidth > table.clientWidth + 1 || right > column.right + 1)
      out.push("table wider than the column: " + start(table));
  }
  for (const entry of d.querySelectorAll(".md-sidebar--secondary .md-ellipsis")) {
    if (entry.scrollWidth > entry.clientWidth + 1) out.push("contents entry cut: " + start(entry));
  }
  const codes = d.querySelectorAll(".md-content pre > code").length;
  document.body.setAttribute("data-layout", JSON.stringify({codes, problems: out}));
}
frame.addEventListener("load", () => setTimeout(check, 1000));
</script></body></html>
"""
"""A page that lays out one page of the site in a 1280 px frame (two sidebars and the column)
and records what does not fit: code past the column, a command or code block that needs
scrolling, a copy button over text, a table wider than the column, a cut contents entry."""


@pytest.fixture(scope="module")
def built_site(tmp_path_factory):
    """The site as `make docs` builds it (strict), into a temporary folder."""
    site = tmp_path_factory.mktemp("site") / "site"
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    command = [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)]
    done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return site


def test_search_works_on_the_site_opened_as_a_file(built_site):
    # The offline plugin writes the index as a script, which the theme loads from file://
    # (where it cannot fetch the JSON index).
    script = (built_site / "search" / "search_index.js").read_text(encoding="utf-8")
    assert script.startswith("var __index = {") and '"location":"guide/store.html"' in script
    assert "stylesheets/extra.css" in (built_site / "index.html").read_text(encoding="utf-8")


def lay_out(chromium: str, site: Path, page: str) -> dict:
    """What :data:`LAYOUT_PROBE` records for ``page`` (a path under ``site``)."""
    probe = site / "layout-probe.html"
    probe.write_text(LAYOUT_PROBE.replace("PAGE", page), encoding="utf-8")
    with tempfile.TemporaryDirectory(prefix="frameskip-chromium-") as profile:
        flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"]
        command = [
            chromium,
            *flags,
            "--disable-background-networking",
            "--allow-file-access-from-files",
            "--virtual-time-budget=20000",
            f"--user-data-dir={profile}",
            "--dump-dom",
            probe.as_uri(),
        ]
        done = subprocess.run(command, capture_output=True, text=True, timeout=300)
    found = re.search(r'data-layout="([^"]*)"', done.stdout)
    assert found, f"{page}: Chromium recorded no layout ({done.stderr[-1000:]})"
    return json.loads(html.unescape(found.group(1)))


@pytest.mark.slow
@pytest.mark.integration
def test_every_page_fits_its_column(built_site):
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("Chromium is not installed (`make system-deps` installs it)")
    pages = sorted(
        p.relative_to(built_site).as_posix()
        for p in built_site.rglob("*.html")
        if p.name not in ("404.html", "layout-probe.html")
    )
    assert {"index.html", "results.html", "guide/store.html"} <= set(pages)
    problems = {}
    for page in pages:
        layout = lay_out(chromium, built_site, page)
        if page == "guide/store.html":  # the probe does see the blocks
            assert layout["codes"] >= 4
        if layout["problems"]:
            problems[page] = layout["problems"]
    assert problems == {}
