site_name: flatswarm
site_description: Distributed nonlinear control of networks of coupled, differentially flat subsystems
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow

nav:
  - Getting started: index.md
  - The paper's experiment: paper.md
  - Your own system: your_own_system.md
  - Swarm scale: swarm_scale.md
  - Flying it: flying.md
  - Comparisons: comparisons.md
  - Beyond the paper: beyond.md
  - Benchmarks: benchmarks.md
  - API reference:
      - api/index.md
      - flatswarm: api/flatswarm.md
      - flatswarm.control: api/control.md
      - flatswarm.systems: api/systems.md
      - flatswarm.experiments: api/experiments.md
      - flatswarm.runtime: api/runtime.md
      - flatswarm.interop: api/interop.md
      - flatswarm.baselines: api/baselines.md

# The benchmark tables are rendered from benchmarks/results/*.json at build time.
hooks:
  - docs/hooks.py

exclude_docs: |
  hooks.py

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.inlinehilite

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            docstring_options:
              # The source documents related parameters together ("lower, upper: ..."), and
              # takes its types from the signatures.
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_symbol_type_heading: true
            show_signature_annotations: false
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: true
            heading_level: 2
