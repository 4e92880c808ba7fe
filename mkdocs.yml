# The docs site: `mkdocs serve` to browse, `mkdocs build --strict` to check (tests/test_docs.py
# builds it and fails on any warning: a broken link, a missing page, an unknown anchor).
site_name: uavnav
site_description: >-
  UAV trajectory optimisation via Improved Noisy DQN: a Gymnasium environment with an exact
  oracle, the paper's four DQN agents and Stable-Baselines3 baselines
docs_dir: docs
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
  - admonition
validation:
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Environment and oracle: environment.md
  - Agents: agents.md
  - Reproductions: reproducing.md
  - Tuning: tuning.md
  - Command line: cli.md
  - Python API: api.md
  - Extending: extending.md
  - Testing: testing.md
  - Decisions: decisions.md
  - Results:
      - "What each folder holds": results/README.md
      - "Every agent tuned, on fresh seeds": results/tuned/report.md
      - "Every agent tuned: what it says": results/tuned/README.md
      - "The tuned preset's agents at their defaults": results/tuned/defaults/report.md
      - "The tuned configs on the paper's reward": results/tuned/paper-reward/report.md
      - "The quick reproduction (make run)": results/quick/report.md
      - "The quick reproduction: the run": results/quick/README.md
      - The paper's experiment: results/paper/report.md
      - The original defaults: results/original-defaults/report.md
      - Ablation: results/ablation/report.md
      - The ablation run: results/ablation/README.md
      - "Our additions, removed": results/ablation-ours/report.md
      - "Our additions, removed: the run": results/ablation-ours/README.md
      - "Our additions, put back into the tuned agent": results/ablation-tuned/report.md
      - "Our additions, put back: the run": results/ablation-tuned/README.md
      - The tuning studies: results/tuning/report.md
      - "The tuning studies: what they say": results/tuning/README.md
# the tuning study's working files (trial run folders, its log) are data, not pages
exclude_docs: |
  results/tuning/*/trials/
  results/tuning/study.log
  results/**/runs/
