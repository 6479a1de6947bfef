# The docs site: `mkdocs build --strict` (tests/test_docs.py builds it; `mkdocs serve` to read it locally).
# Every result figure a page quotes is a {{ result(...) }} / {{ result_table(...) }} macro of docs/hooks.py,
# filled from the result files of studies/quick.toml (run by the docs build when they are missing).
site_name: flexopt
site_description: Rest-to-rest motion of planar flexible manipulators through backward recursion
repo_url: ""
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
hooks:
  - docs/hooks.py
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
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: numpy
            # the numpydoc sections as lists (a "tf, t_after : float" entry documents two names at once)
            docstring_section_style: list
            extensions: [docs/griffe_names.py]
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - Reproduce the paper: tutorials/paper.md
      - Your own arm: tutorials/own-arm.md
      - How robust is a plan: tutorials/robustness.md
      - Take a plan to a real arm: tutorials/real-arm.md
      - A cluster run: tutorials/cluster.md
  - Reference:
      - Study files: reference/study-file.md
      - Results files: reference/results-files.md
      - Command line: reference/cli.md
      - Install routes: reference/install.md
  - Topics:
      - Reports: reports.md
      - Lab (export and identify): lab.md
      - Testbed: testbed.md
      - Performance: performance.md
  - How it is built: how-it-is-built.md
  - Benchmarks: benchmarks.md
  - API:
      - flexopt.model: api/model.md
      - flexopt.numerics: api/numerics.md
      - flexopt.trajectories: api/trajectories.md
      - flexopt.control: api/control.md
      - flexopt.simulation: api/simulation.md
      - flexopt.planners: api/planners.md
      - flexopt.studies: api/studies.md
      - flexopt.reports: api/reports.md
      - flexopt.diagnostics and flexopt.solvers: api/misc.md
