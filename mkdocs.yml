# The jaxacc documentation site: `pip install -e ".[docs]"`, then `mkdocs build --strict`
# (or `mkdocs serve`). The build needs no network: no plugin fetches anything, the theme's
# fonts are off (system fonts), and MathJax is a script tag the reader's browser loads.
site_name: jaxacc
site_description: A differentiable, batched simulator of piston-type hydro-pneumatic accumulators
repo_name: jaxacc
docs_dir: docs
site_dir: site
strict: true

# Not pages of the site: the result tables that experiments/docs_figures.py writes for the pages
# to include (pymdownx.snippets).
exclude_docs: |
  snippets/

theme:
  name: material
  font: false  # no Google Fonts request from the reader's browser
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow
  palette:
    - scheme: default
      toggle:
        icon: material/weather-night
        name: dark mode
    - scheme: slate
      toggle:
        icon: material/weather-sunny
        name: light mode

plugins:
  - search  # built in, offline
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: true
            show_root_heading: true
            show_root_full_path: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            show_if_no_docstring: false

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.snippets:
      base_path: [docs/snippets]
      check_paths: true  # a missing snippet fails the build

extra_javascript:
  - javascripts/mathjax.js
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Gallery: gallery.md
  - The model: model.md
  - Commands:
      - simulate: simulate.md
      - sweep: sweep.md
      - montecarlo: montecarlo.md
      - fit: fit.md
      - "fit: diagnostics": fit-diagnostics.md
      - monitor: monitor.md
      - "size and precharge": sizing.md
      - "export-fmu and the component API": system.md
      - "sweep and montecarlo on a cluster": cluster.md
  - Bring your own accumulator:
      - Config reference: config-reference.md
      - Measurement CSV format: measurement-csv.md
  - Errors and status codes: errors.md
  - Python API: api.md
  - Validation: validation.md
  - Performance: performance.md
