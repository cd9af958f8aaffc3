site_name: softgrasp
site_description: Optimal grasping of soft objects with two robotic fingers, after H. Lin's thesis
docs_dir: docs
site_dir: build/site
# Pages are plain .html files, so the built site also reads from the file system (file://).
use_directory_urls: false
strict: true
exclude_docs: |
  hooks.py

theme:
  name: material
  font: false  # no web fonts: the site must work offline
  features:
    - navigation.tabs
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - navigation.footer
    - toc.follow
    - search.highlight
    - content.code.copy
  palette:
    - scheme: default
      primary: indigo
      accent: indigo

hooks:
  - docs/hooks.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_root_heading: false
            show_root_toc_entry: false
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            show_submodules: false
            show_if_no_docstring: true

markdown_extensions:
  - abbr
  - admonition
  - attr_list
  - def_list
  - footnotes
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - Tutorials:
      - tutorials/index.md
      - "2D: squeeze and resistance": tutorials/squeeze-and-resistance.md
      - "3D: picking up a solid": tutorials/pickup.md
      - The operator console: tutorials/console.md
  - How-to guides:
      - how-to/index.md
      - Run on the real rig: how-to/real-rig.md
      - Calibrate a rig: how-to/calibration.md
      - Dry-run before anything moves: how-to/dry-run.md
      - Manage users and accounts: how-to/users.md
      - Use PostgreSQL: how-to/postgresql.md
      - Use the viewer: how-to/viewer.md
      - Plan a grasp: how-to/plan.md
      - Install from a wheel: how-to/wheel.md
  - Reference:
      - reference/index.md
      - Scenario and result format: reference/scenario-format.md
      - Result files: reference/result-files.md
      - Command line: reference/cli.md
      - HTTP API (OpenAPI): reference/http-api.md
      - Console rules: reference/console.md
      - Execution on the rig: reference/execution.md
      - Python API: reference/python/index.md
  - Explanation:
      - explanation/index.md
      - Thesis mapping: explanation/thesis-mapping.md
      - The factor-once reduction: explanation/reduction.md
      - The event engine: explanation/event-engine.md
      - The pickup (Algorithm 2): explanation/pickup.md
      - Decisions and deviations: explanation/decisions.md
      - Layout and design: explanation/architecture.md
      - Known limits: explanation/limits.md
  - Validation:
      - validation/index.md
      - "2D Hertz and Cattaneo–Mindlin": validation/contact-2d.md
      - "§4.4 in simulation": validation/section44.md
      - "§4.4 investigated": validation/section44-investigation.md
      - "3D Hertz and Cattaneo–Mindlin": validation/contact-3d.md
      - "§5.5 reproduced": validation/pickup.md
      - "Lift decision under refinement": validation/lift-convergence.md
  - Benchmarks:
      - benchmarks/index.md
      - 2D reduction: benchmarks/reduction-2d.md
      - 2D event engine: benchmarks/events.md
      - 3D reduction: benchmarks/reduction-3d.md
      - 3D pickup: benchmarks/pickup.md
      - Grasp planning: benchmarks/plan.md
      - Result store: benchmarks/store.md
      - Start-up: benchmarks/startup.md
      - Viewer: benchmarks/viewer.md
      - Console, STOP, durability: benchmarks/console.md
