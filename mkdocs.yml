site_name: fmukf
site_description: Kalman-type state estimation (EKF, SR-EKF, UKF, SR-UKF) for plant models packaged as FMUs
docs_dir: docs
site_dir: site
theme:
  name: mkdocs
extra_css:
  - stylesheets/extra.css
exclude_docs: |
  hooks/
hooks:
  - docs/hooks/cli_reference.py
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            extensions:
              - docs/hooks/griffe_roles.py:SphinxRolesAsCode
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
  - admonition
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Tutorial: tutorial.md
  - How-to:
      - Your own FMU: own-fmu.md
      - Measure only some outputs: howto/measure-some-outputs.md
      - Tune Q and R: tuning.md
      - Estimate a parameter: howto/estimate-a-parameter.md
      - Run a fleet across machines safely: howto/fleet-across-machines.md
      - Use the estimator FMU in a controller: howto/estimator-in-a-controller.md
  - Guide:
      - Command line: commands.md
      - Outputs: outputs.md
      - Python: python.md
      - Conventions: conventions.md
      - The filter as an FMU: export.md
  - Reference:
      - Spec format: spec.md
      - CLI reference: cli.md
      - CLI notes: cli-notes.md
      - API:
          - fmukf: api/index.md
          - fmukf.filters: api/filters.md
          - fmukf.models: api/models.md
          - fmukf.io: api/io.md
          - fmukf.spec: api/spec.md
  - Background:
      - Architecture: architecture.md
      - What each package holds: packages.md
      - The crane: crane.md
      - Performance: performance.md
      - Limits: limits.md
      - Security: security.md
