# The documentation site: `mkdocs build --strict` (offline: no fonts, scripts or plugins
# that fetch anything). Tutorials are the tested scripts in docs/tutorials/, included
# into the pages with pymdownx.snippets; tests/test_docs.py runs them and this build.
site_name: casn_marl
site_description: >-
  Context-appropriate social navigation among construction workers: a batched,
  tensor-native crowd simulator with PettingZoo and TorchRL views.
docs_dir: docs
site_dir: site
strict: true
validation:
  anchors: warn # a broken #anchor in a page link fails the strict build
  unrecognized_links: warn

theme:
  name: material
  font: false # no Google Fonts: the build and the site work offline
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    primary: amber
    accent: deep orange

exclude_docs: |
  __pycache__/
  /hooks/

hooks:
  - docs/hooks/crossrefs.py
  - docs/hooks/cli_reference.py # the CLI reference page, from casn's argparse parser

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight:
      anchor_linenums: true
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # The docstrings group related parameters ("a, b: ...") and leave types to
              # the signatures; griffe would warn about both.
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_if_no_docstring: true # constants documented with "#:" comments
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            merge_init_into_class: true
            show_signature_annotations: false
            separate_signature: true
            filters: ["!^_"]

nav:
  - Home: index.md
  - Installation: installation.md
  - Tutorials:
      - 1. Quickstart: quickstart.md
      - 2. The CASN model: model.md
      - 3. PettingZoo usage: pettingzoo.md
      - 4. Training with TorchRL: training.md
      - 5. Swapping human policies for ablations: ablations.md
      - 6. Writing a curriculum: curriculum.md
      - 7. Reproducing the paper: reproduce.md
      - 8. Performance: performance.md
      - 9. Workers as agents (MARL): marl.md
      - 10. Train with TorchRL's MAPPO: mappo.md
      - 11. Use with Gymnasium vector envs and CleanRL-style loops: gym_vector.md
      - 12. Scaling out: scaling.md
      - 13. Explicit crowds: crowds.md
      - 14. Human policies in training: human_policies.md
      - 15. Construction sites: sites.md
      - 16. A custom layout: custom_layout.md
  - Reference:
      - Results: results.md
      - Architecture: architecture.md
      - Environment cards: environments.md
      - Command line: cli.md
      - FAQ and troubleshooting: faq.md
      - Changelog: changelog.md
  - API reference:
      - casn_marl: api/casn_marl.md
      - casn_marl.world: api/world.md
      - casn_marl.world.world: api/world_world.md
      - casn_marl.world.state: api/world_state.md
      - casn_marl.world.rules: api/world_rules.md
      - casn_marl.world.courses: api/world_courses.md
      - casn_marl.world.worker_rules: api/world_worker_rules.md
      - casn_marl.world.host: api/world_host.md
      - casn_marl.world.bank: api/world_bank.md
      - casn_marl.world.memo: api/world_memo.md
      - casn_marl.world.equipment: api/world_equipment.md
      - casn_marl.world.decoding: api/world_decoding.md
      - casn_marl.world.plans: api/world_plans.md
      - casn_marl.world.obstacles: api/world_obstacles.md
      - casn_marl.world.obstacles_numba: api/world_obstacles_numba.md
      - casn_marl.world.safety: api/world_safety.md
      - casn_marl.config: api/config.md
      - casn_marl.checks: api/checks.md
      - casn_marl.worker_types: api/worker_types.md
      - casn_marl.actions: api/actions.md
      - casn_marl.geometry: api/geometry.md
      - casn_marl.arrays: api/arrays.md
      - casn_marl.forking: api/forking.md
      - casn_marl.scenarios: api/scenarios.md
      - casn_marl.rng: api/rng.md
      - casn_marl.humans: api/humans.md
      - casn_marl.orca: api/orca.md
      - casn_marl.orca_obstacles: api/orca_obstacles.md
      - casn_marl.orca_obstacle_lines: api/orca_obstacle_lines.md
      - casn_marl.orca_numba: api/orca_numba.md
      - casn_marl.layouts: api/layouts.md
      - casn_marl.layout_sampling: api/layout_sampling.md
      - casn_marl.layout_equipment: api/layout_equipment.md
      - casn_marl.behaviours: api/behaviours.md
      - casn_marl.metrics: api/metrics.md
      - casn_marl.observations: api/observations.md
      - casn_marl.pettingzoo_env: api/pettingzoo_env.md
      - casn_marl.gym_env: api/gym_env.md
      - casn_marl.torchrl: api/torchrl.md
      - casn_marl.render: api/render.md
      - casn_marl.evaluation: api/evaluation.md
      - casn_marl.robot_policies: api/robot_policies.md
      - casn_marl.compare: api/compare.md
      - casn_marl.ablation: api/ablation.md
      - casn_marl.curriculum: api/curriculum.md
      - casn_marl.shipped: api/shipped.md
      - casn_marl.models: api/models.md
      - casn_marl.algorithms: api/algorithms.md
      - casn_marl.checkpoint: api/checkpoint.md
      - casn_marl.training: api/training.md
      - casn_marl.cli: api/cli.md
      # A new module: add a page (docs/api/<name>.md with `::: casn_marl.<module>`) here;
      # tests/test_docs.py imports every page's module.
