site_name: mpc-track
site_description: Tracking controllers for a differential-drive robot among obstacles, compared on one problem, one cost and the same noise.
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

# the results page's run outputs (the tables its runs write beside their figures): not pages of the site
exclude_docs: |
  /results/*/*.md

theme:
  name: material
  font: false
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow

nav:
  - Home: index.md
  - User guide: guide.md
  - The problem: problem.md
  - Controllers: controllers.md
  - Safety shield: shield.md
  - Gymnasium environment: gym.md
  - Results: results/index.md
  - Design record: design.md
  - API reference:
      - api/index.md
      - Scenario and problem data: api/scenario.md
      - Moving agents: api/agents.md
      - Controllers: api/controllers.md
      - Simulation and metrics: api/simulation.md
      - Gymnasium environment: api/gym.md
      - Experiments and suite: api/experiments.md
      - Dynamic programming (dp): api/dp.md
      - The lab's results framework: api/results.md
      - Plugins: api/plugins.md
  - Changelog: changelog.md

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: numpy
            docstring_options:
              ignore_init_summary: true
            show_source: false
            members_order: source
            show_signature: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
            merge_init_into_class: true
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            show_bases: true
            heading_level: 2
            filters: ["!^_"]
            extensions:
              - tools/griffe_docs.py:OptionDocs
              - tools/griffe_docs.py:SphinxRoles
