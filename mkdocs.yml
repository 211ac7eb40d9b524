# The API reference site: bash scripts/docs.sh (strict) -> site/. The API pages, the examples and the
# README's library example are generated at build time by scripts/docs_pages.py (a hook).
site_name: pbrl_torchrl
site_description: Population-based reinforcement learning on TorchRL and batched MuJoCo
docs_dir: docs
site_dir: site
use_directory_urls: false  # the built site also reads from file:// (no server needed)

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    primary: deep orange

hooks:
  - scripts/docs_pages.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            extensions:
              - scripts/docs_pages.py:SphinxRoles
            docstring_style: google
            docstring_options:
              warn_missing_types: false  # the annotations are in the signatures; docstrings need not repeat them
            show_source: false
            show_root_heading: false
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: true
            heading_level: 2
            merge_init_into_class: true

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

validation:
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - User guide:
      - Architecture: architecture.md
      - PBT choices (PB2, ready window, replay): pbt.md
      - Your own networks and hyperparameters: own_code.md
      - The batched MuJoCo engine: engine.md
      - Manipulation tasks: manipulation.md
      - Quadruped rough terrain: quadruped.md
      - DeepMind Control Suite: dmc.md
      - PBRL-SAC and PBRL-DDPG: offpolicy.md
      - Distributed populations: distributed.md
      - Campaigns on a SLURM cluster: cluster.md
      - Reliability: reliability.md
      - Security: security.md
      - Dependencies: dependencies.md
  - Results: results.md
  - Benchmarks: benchmarks.md
