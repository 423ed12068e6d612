# The documentation site (issue 29): `make docs` builds it into site/, `make docs-serve` serves
# it on http://127.0.0.1:8001. docs_gen/hooks.py adds the references, generated from the code,
# and the pages whose source stays at the root (RESULTS.md, BENCHMARKS.md).
site_name: LLM reward oracle
site_description: A reward oracle that shapes highway-env DQN rewards with the driving advice of an LLM, a distilled surrogate or a rule-based driver.
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
hooks:
  - docs_gen/hooks.py
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
# Every warning fails the strict build: a link to a missing page or anchor, a page left out of
# the navigation.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - The oracle: guides/oracle.md
      - The LLM links and the budget: guides/llm.md
      - Training: guides/training.md
      - Evaluation and studies: guides/evaluation.md
      - The surrogate and the distiller: guides/surrogate.md
      - Replicas: guides/replicas.md
      - Sweeps: guides/sweeps.md
      - MACBF: guides/macbf.md
  - The dashboard: dashboard.md
  - Results:
      - Results: results.md
      - The thesis study's report: results/thesis-report.md
  - Benchmarks:
      - Benchmarks: benchmarks.md
      - Superseded runs: benchmarks-history.md
      - Earlier runs, as written: benchmarks-notebook.md
  - Reference:
      - HTTP: reference/http.md
      - Settings: reference/settings.md
      - Command lines: reference/commands.md
      - Make targets: reference/make.md
  - Design: design.md
  - Development: development.md
