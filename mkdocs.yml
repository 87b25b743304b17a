site_name: eleg
site_description: Design, simulate, run and compare compliantly actuated legs (the eLeg)
docs_dir: docs
site_dir: site
strict: true
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - The model: model.md
  - Configs: configs.md
  - Commands: commands.md
  - The run directory: run-directory.md
  - Watching live: live.md
  - Hardware: hardware.md
  - Results: results.md
  - Development: development.md
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
    - search.highlight
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.superfences
  - mkdocs-click
extra_javascript:
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js
hooks:
  - docs/hooks.py
validation:
  links:
    not_found: warn
    anchors: warn
exclude_docs: |
  hooks.py
