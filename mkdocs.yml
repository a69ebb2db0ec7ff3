site_name: morse-rl
site_description: Automatic reward shaping from multi-objective human heuristics (MORSE)
docs_dir: docs
site_dir: site
# `make docs` builds with --strict: a broken link, a missing snippet or a docstring griffe cannot parse fails.
strict: true
validation:
  omitted_files: warn # every page is in the nav
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn # a link to a heading that does not exist fails too

theme:
  name: material
  font: false # no web fonts: the site builds and reads offline
  features:
    - content.code.copy
    - navigation.sections
    - navigation.top
    - toc.follow

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  # The results pages include the committed reports under results/ verbatim (`--8<-- "results/..."`).
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            docstring_options:
              # Types live in the signatures (every function is annotated), not in the docstrings.
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_submodules: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            merge_init_into_class: true
            filters: ["!^_"]
            heading_level: 2

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Declaring tasks: tasks.md
  - Methods: methods.md
  - Configuration: configuration.md
  - Integrations: integrations.md
  - Architecture: architecture.md
  - Results:
      - Overview: results/index.md
      - Synthetic landscapes: results/synthetic.md
      - Multi-objective CartPole: results/cartpole.md
      - PPO and throughput: results/ppo.md
      - MuJoCo: results/mujoco.md
      - Isaac-half tasks: results/isaac.md
      - Opt-in settings: results/opt-in.md
      - Appendix analyses: results/analyses.md
      - Two-stage pipeline (DR): results/dr.md
      - Committed reports:
          - results/synthetic: results/files/synthetic.md
          - results/synthetic_d9: results/files/synthetic-d9.md
          - results/synthetic_d13: results/files/synthetic-d13.md
          - results/cartpole: results/files/cartpole.md
          - results/ppo_parity: results/files/ppo-parity.md
          - results/isaac_headline: results/files/isaac-headline.md
          - results/isaac_log_all: results/files/isaac-log-all.md
          - results/isaac_optuna: results/files/isaac-optuna.md
          - results/isaac_pbt: results/files/isaac-pbt.md
          - results/isaac_headline_3762847: results/files/isaac-headline-3762847.md
          - results/isaac_headline_dbe9bc5: results/files/isaac-headline-dbe9bc5.md
          - results/headline/hopper: results/files/headline-hopper.md
          - results/headline/walker2d: results/files/headline-walker2d.md
          - results/mujoco_optuna_hard: results/files/mujoco-optuna-hard.md
          - results/mujoco_pbt: results/files/mujoco-pbt.md
          - results/adam_step_hopper: results/files/adam-step-hopper.md
          - results/samplers_rl/hopper: results/files/samplers-rl-hopper.md
          - results/samplers_rl/quadcopter: results/files/samplers-rl-quadcopter.md
          - results/headline_afd6b0a/halfcheetah: results/files/headline-halfcheetah-afd6b0a.md
          - results/tuning/halfcheetah_window: results/files/tuning-halfcheetah-window.md
          - results/tuning/halfcheetah_min_try: results/files/tuning-halfcheetah-min-try.md
          - results/tuning/quadcopter_min_try: results/files/tuning-quadcopter-min-try.md
          - results/tuning/quadcopter_long_try: results/files/tuning-quadcopter-long-try.md
          - results/tuning/quadcopter_log_explore: results/files/tuning-quadcopter-log-explore.md
          - results/tuning/quadcopter_landed_vector: results/files/tuning-quadcopter-landed-vector.md
          - results/tuning/quadcopter_log_all: results/files/tuning-quadcopter-log-all.md
          - results/tuning/quadcopter_log_all_d5: results/files/tuning-quadcopter-log-all-d5.md
          - results/estimators/cartpole_success: results/files/estimators-cartpole-success.md
          - results/headline_1484826/hopper: results/files/headline-hopper-1484826.md
          - results/dr: results/files/dr.md
          - results/headline_8f6ad65/hopper: results/files/headline-hopper-8f6ad65.md
          - results/headline_pilot_1m: results/files/headline-pilot-1m.md
          - results/mujoco_headline: results/files/mujoco-headline.md
          - results/mujoco: results/files/mujoco.md
          - results/mujoco_long: results/files/mujoco-long.md
          - results/halfcheetah_8m: results/files/halfcheetah-8m.md
          - results/mujoco_optuna: results/files/mujoco-optuna.md
          - results/mujoco_damping: results/files/mujoco-damping.md
          - results/halfcheetah_8m_freeze: results/files/halfcheetah-8m-freeze.md
          - results/mujoco_long_freeze: results/files/mujoco-long-freeze.md
          - results/mujoco_long_floor: results/files/mujoco-long-floor.md
          - results/mujoco_floor: results/files/mujoco-floor.md
          - results/mujoco_floor_base: results/files/mujoco-floor-base.md
  - Reproducing the paper: reproducing.md
  - API reference:
      - morse: api/index.md
      - morse.tasks: api/tasks.md
      - morse.trainer: api/trainer.md
      - morse.inner: api/inner.md
      - morse.outer: api/outer.md
      - morse.weights: api/weights.md
      - morse.integrations: api/integrations.md
      - morse.envs: api/envs.md
      - morse.benchmarks: api/benchmarks.md
      - morse.plotting: api/plotting.md
      - morse.utils: api/utils.md
