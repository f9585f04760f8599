# The documentation site: `make docs` builds it into build/site/ (warnings are errors: strict).
# Pages are the Markdown files under docs/, which also read as they are on a repository page.
site_name: overbench
site_description: A benchmark harness for remedies of value overestimation in deep reinforcement learning
docs_dir: docs
site_dir: build/site
strict: true
use_directory_urls: false          # plain .html files: the site also works opened from disk
exclude_docs: |
  *.py
theme:
  name: material
  font: false                      # no web fonts: the site needs no network
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo
hooks:
  - bench/cli/docs/site.py         # links from docs/ to repository files; reST roles in docstrings
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: null
            extensions: [bench/cli/docs/site.py:RstRoles]
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            heading_level: 2
            show_if_no_docstring: false
            filters: ["!^_"]
markdown_extensions:
  - tables
  - admonition
  - attr_list
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: info                # the hook checks every relative link itself (links that leave docs/ too)
    absolute_links: warn
    unrecognized_links: warn
    anchors: warn
nav:
  - Home: index.md
  - Tutorial:
      - Your first benchmark: tutorial/first-benchmark.md
      - Your first study on n: tutorial/first-study.md
  - How-to guides:
      - Add an algorithm: how-to/add-an-algorithm.md
      - Add a suite: how-to/add-a-suite.md
      - Add an instrument: how-to/add-an-instrument.md
      - Run on a Ray cluster: how-to/run-on-a-cluster.md
      - Reproduce the campaign: how-to/reproduce-the-campaign.md
      - Tune n: how-to/tune-n.md
      - Resume after a crash: how-to/resume-after-a-crash.md
      - Measure performance: how-to/measure-performance.md
      - Watch runs in TensorBoard: how-to/watch-runs-in-tensorboard.md
  - Reference:
      - Command line: reference/cli.md
      - Configuration: reference/config.md
      - Algorithms: reference/algorithms.md
      - Suites: reference/suites.md
      - Run database and outputs: reference/storage.md
      - Code layout: reference/layout.md
      - Tests: reference/tests.md
      - API:
          - algorithms: reference/api/algorithms.md
          - suites: reference/api/suites.md
          - bench.measure: reference/api/measure.md
          - bench.report: reference/api/report.md
  - Explanation:
      - The remedies: explanation/remedies.md
      - Overestimation instruments: explanation/instruments.md
      - Statistics and verdicts: explanation/statistics.md
      - Guarantees: explanation/guarantees.md
      - Performance: explanation/performance.md
      - Departures from the papers: explanation/departures.md
