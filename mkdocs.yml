site_name: dvl-deeponet
site_description: Train, compare and deploy learned DVL velocity estimators (DVL-DeepONet and baselines) on the A-KIT AUV data
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
nav:
  - Home: index.md
  - User guide: guide.md
  - Results: results.md
  - Deploying: deploying.md
  - When something goes wrong: troubleshooting.md
  - Speed: speed.md
  - Design: design.md
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.highlight
  - pymdownx.superfences
# --strict turns every warning into a failure: a broken link, a missing page and a missing anchor alike.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
