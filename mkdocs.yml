# The project's documentation: `mkdocs serve` (live at http://127.0.0.1:8000/) or
# `mkdocs build --strict` (into site/; open site/index.html).  tests/test_docs.py builds it with --strict and runs
# every code block of the tutorials.  Everything needed is in the `test` extra.
site_name: casadi_hbm
site_description: Multi-harmonic balance of friction-damped structures (bladed disks) on CasADi
site_author: The casadi_hbm developers
copyright: Copyright (c) 2026 The casadi_hbm developers, MIT License
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: false   # site/index.html opens from disk, no server needed

theme:
  name: mkdocs
  highlightjs: false        # it loads from a CDN; the built pages work offline without it
  navigation_depth: 3

# docs/ also holds the reproduction outputs the README links (figures, summary.md, CSVs);
# they are published as they are.  The build hook is not a page.
exclude_docs: |
  /_hooks/

hooks:
  - docs/_hooks/reference.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
  - admonition
  - def_list

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_root_toc_entry: true
            heading_level: 3
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: false
            show_bases: false
            show_if_no_docstring: false
            show_attribute_values: false

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The model and its equations: model.md
  - 'Design notes: measured CasADi choices': design-notes.md
  - 'Contact laws: the built-in ones, adding one': contact-laws.md
  - 'Nonlinear modes: frequency and damping against amplitude': nonlinear-modes.md
  - 'Finite-element sectors: from matrix files to a friction FRF': fe.md
  - Tutorials:
      - Reproduce the paper: tutorials/reproduce.md
      - Your own system with a friction contact: tutorials/own-system.md
      - A mistuning study (process pool, Dask): tutorials/mistuning.md
      - The optimal and the robust normal load: tutorials/optimal-load.md
  - Reference:
      - Command line: reference/cli.md
      - Python API: reference/api.md
  - Reproduction outputs:
      - Figures, verification, robustness: outputs.md
      - Comparison with the paper (summary.md): summary.md
