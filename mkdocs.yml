# The documentation site: `make docs` (mkdocs build --strict, so a broken link fails CI).
site_name: datafactory
site_description: A reproducible dataset factory for learned drone exploration (GoToNet labels) without Unreal or AirSim
docs_dir: docs
site_dir: out/site
strict: true
exclude_docs: |
  hooks.py
hooks:
  - docs/hooks.py
theme:
  name: material
  font: false          # no fonts fetched from elsewhere: the site opens offline
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
  - attr_list
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Making data:
      - Run manifests: manifests.md
      - Commands: commands.md
      - Labels: labels.md
      - Render backends: render-backends.md
      - Audits: audits.md
      - Running on a Dask cluster: cluster.md
  - Using data:
      - Output layout: output.md
      - Reading a dataset: reading.md
      - Exporting: exporting.md
      - Training GoToNet: training.md
      - Test flights: flights.md
      - An exploration environment: environment.md
  - Maintaining:
      - The manifest hash, and upgrading: upgrading.md
      - How the code is laid out: layout.md
      - What changed the headline figures: changelog.md
      - Conventions: conventions.md
