site_name: mpc-teleop
site_description: Assisted tele-operation of a MAV along an inspection trajectory
docs_dir: docs
site_dir: site
strict: true
theme:
  name: readthedocs
hooks:
  - docs/hooks/results.py
exclude_docs: |
  hooks/
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
markdown_extensions:
  - tables
  - toc:
      permalink: true
nav:
  - Overview: index.md
  - Choices the paper leaves open: paper-choices.md
  - Missions: missions.md
  - Configuration: configuration.md
  - Speed laws: speed-laws.md
  - Safety: safety.md
  - Perception and estimation: perception.md
  - On-board runtime: runtime.md
  - Hardware and real flight: hardware.md
  - Ground station: ground-station.md
  - Robustness: robustness.md
  - Benchmarks: benchmarks.md
