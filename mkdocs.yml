site_name: cembond_jax
site_description: Differentiable JAX model of liquid-to-solid bonding in drying brine-wetted granular media
docs_dir: docs
strict: true
theme:
  name: material
  font: false  # system fonts: the site reads offline and fetches nothing
  features:
    - navigation.sections
    - content.code.copy
  palette:
    primary: blue grey
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Model and equations: model.md
  - Data formats: data.md
  - Calibration: calibration.md
  - Design of drying conditions: design.md
  - Architecture: architecture.md
  - Performance: performance.md
  - API reference: api.md
hooks:
  - mkdocs_hooks.py
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            # The docstrings give units in the text, not types; "rtol, atol:" documents
            # two parameters in one entry. Neither is an error of the reference.
            docstring_options:
              warn_missing_types: false
              warn_unknown_params: false
            show_source: false
            show_root_heading: true
            filters: ["!^_"]
            show_if_no_docstring: true
            members_order: source
            heading_level: 3
            show_signature_annotations: true
            separate_signature: true
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
