site_name: ocrl
site_description: Optimal control first, reinforcement learning where the model falls short.
repo_url: ""
docs_dir: docs
site_dir: build/site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Examples: examples.md
  - Guide:
      - Models: guide/models.md
      - Optimal control and NMPC: guide/ocp.md
      - Estimation: guide/estimation.md
      - Reliability on real data: guide/reliability.md
      - Learning beside the controller: guide/learning.md
      - Studies and the study engine: guide/studies.md
      - Command line: guide/cli.md
      - Benchmarks: guide/benchmarks.md
      - Development: guide/development.md
  - Studies:
      - Swing-up and the regret study (Ch. 3): studies/swingup.md
      - Leo squatting and compensators (Ch. 4): studies/squat.md
      - Leo walking and exploration damage (Ch. 2): studies/walking.md
      - Difference models (Ch. 5): studies/diffmodel.md
      - Curriculum learning (Ch. 6): studies/curriculum.md
  - API reference:
      - ocrl.models: api/models.md
      - ocrl.ocp: api/ocp.md
      - ocrl.estimation: api/estimation.md
      - ocrl.learning: api/learning.md
      - ocrl.benchmarks: api/benchmarks.md
      - ocrl.io: api/io.md
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          # the package as installed (ocrl/<folder> for each top-level folder), built by `make docs`
          paths: [build/pkg]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            show_if_no_docstring: false
            heading_level: 2
