# The docs site: `mkdocs build --strict` (tests/test_docs.py builds it; `mkdocs serve` previews it).
site_name: nistbench
site_description: Symbolic state estimation for contact-rich robot insertion on the NIST Assembly Task Board 1
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - scheme: slate
      toggle:
        icon: material/brightness-4
        name: Light mode

exclude_docs: |
  hooks.py

hooks:
  - docs/hooks.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight:
      anchor_linenums: true
  - pymdownx.inlinehilite
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            show_source: false
            show_if_no_docstring: false
            merge_init_into_class: true
            show_root_heading: true
            show_root_full_path: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - Bring your own bag: bring-your-own-bag.md
      - Add an estimator: add-an-estimator.md
      - Add a domain: add-a-domain.md
      - Labeling: labeling.md
      - Scaling out on Ray: scale-out.md
  - Reference:
      - Design notes: design.md
      - Recording format v1.1: recording-format.md
      - The simulator: simulator.md
      - "nist-sim-v2: real-world references": simulator-v2-references.md
      - The methods: methods.md
      - The benchmark and its results: benchmarks.md
      - The closed loop: online.md
  - API:
      - nistbench.recording: api/recording.md
      - nistbench.dataset: api/dataset.md
      - nistbench.estimation.base: api/estimation-base.md
      - nistbench.estimation.bayes_filter: api/estimation-bayes-filter.md
      - nistbench.bench.evaluate: api/bench-evaluate.md
      - nistbench.online.experiment: api/online-experiment.md
      - nistbench.cache: api/cache.md
      - nistbench.executors: api/executors.md
