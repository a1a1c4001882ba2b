site_name: blockmover
site_description: Source-target inference models for spatial block-moving instructions (Tan & Bansal, AAAI 2018) on the Bisk et al. 2016 blocks data
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - search.highlight
    - content.code.copy

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: false
            show_root_toc_entry: false
            members_order: source
            filters: ["!^_"]
            heading_level: 3

markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences

validation:
  nav:
    omitted_files: info
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: info
    unrecognized_links: warn

exclude_docs: |
  world.json

nav:
  - Home: index.md
  - Usage: usage.md
  - Results: results.md
  - Placement: placement.md
  - Labeled data: labeled.md
  - Fidelity: fidelity.md
  - The best model: best.md
  - The protocol: protocol.md
  - Speed: speed.md
  - Reproduce, sweep, cluster: reproduce.md
  - Errors and safety: safety.md
  - Disk errors and interrupted runs: disk-errors.md
  - Deviations: deviations.md
  - Design: design.md
  - API reference: api.md
