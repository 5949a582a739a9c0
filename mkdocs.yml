# The documentation site: `make docs` builds it into site/ (offline); `make test` builds it
# in strict mode, so a broken link, a missing reference or a docstring that does not render
# fails the build.
site_name: FrameSkip
site_description: >-
  Frame-importance scoring and ratio-aware pruning of robot demonstrations for VLA training.
docs_dir: docs
site_dir: site
strict: true
# Pages as page.html, so the site opens from disk (file://) as well as from a server; the
# offline plugin (below) makes search work there too.
use_directory_urls: false
# The griffe extension the reference uses (docs/hooks/), not a page.
exclude_docs: |
  /hooks/

# Broken links, anchors and absolute links are errors under strict mode.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  not_found: warn

theme:
  name: material
  font: false  # the system's fonts: nothing is fetched when a page is opened
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - toc.follow
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: Light mode}

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guide:
      - Scoring a dataset: guide/scoring.md
      - Reports and inspection: guide/reports.md
      - Training with LeRobot: guide/training-lerobot.md
      - Check it on your own data: guide/ab.md
      - tf.data and RLDS: guide/tfdata-rlds.md
      - The frame store: guide/store.md
      - Trimming and exporting: guide/trim-export.md
      - The Meta-World harness: guide/harness.md
      - Performance: guide/performance.md
      - Configuration: guide/configuration.md
      - Project layout: guide/layout.md
  - Method as implemented: method.md
  - Results: results.md
  - API reference:
      - Overview: reference/index.md
      - frameskip: reference/frameskip.md
      - frameskip.config: reference/config.md
      - frameskip.cache: reference/cache.md
      - frameskip.sources: reference/sources.md
      - frameskip.training: reference/training.md
      - frameskip.framestore: reference/framestore.md
      - frameskip.report: reference/report.md
      - frameskip.stats: reference/stats.md
      - frameskip.ab: reference/ab.md
      - frameskip.visual: reference/visual.md

# Code blocks wrap inside the column, wide tables fit or scroll, contents entries wrap.
extra_css:
  - stylesheets/extra.css

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight:
      pygments_lang_class: true  # language-bash etc. on each block, for extra.css
  - pymdownx.inlinehilite
  - pymdownx.superfences

plugins:
  - search
  # The search index inlined into the pages: search works on site/index.html opened as a
  # file, with no server (a served site works as well).
  - offline
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            extensions:
              - docs/hooks/sphinx_roles.py:SphinxRoles
            docstring_style: google
            # Parameters are annotated where it helps (mypy is moderate here); a documented
            # parameter that does not exist still fails the build.
            docstring_options:
              warn_missing_types: false
              warn_unknown_params: true
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            heading_level: 2
            show_if_no_docstring: false
            filters: ["!^_"]
