site_name: rcci-cosim
site_description: FMI co-simulation toolkit for predictive second-order sliding control (PSSC) of RCCI engines
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  hooks.py
  griffe_rest.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

hooks:
  - docs/hooks.py

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # numpy: our few Parameters/Returns sections; the reST markup around them: docs/griffe_rest.py
            docstring_style: numpy
            extensions:
              - docs/griffe_rest.py:RestToMarkdown
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            merge_init_into_class: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - User guide:
      - Commands: guide/commands.md
      - Run a scenario: guide/run.md
      - Scenarios and maps: guide/scenarios.md
      - Connection maps and units: connection-maps.md
      - Our FMUs: guide/fmus.md
      - Native FMUs: native-fmus.md
      - Bring your own engine: guide/own-engine.md
      - Simulink and other tools: other-tools.md
      - SSP export: guide/ssp.md
      - Regression of an exchanged FMU: guide/regress.md
      - Campaigns: campaigns.md
      - Fault isolation: guide/isolation.md
      - Fuzzing an FMU: guide/fuzz.md
      - Testing and development: guide/development.md
  - Reference:
      - FMU variables: reference/fmus.md
      - Status bits: reference/status.md
      - Command line: reference/cli.md
      - Python API:
          - Controllers: reference/api/controller.md
          - Plant: reference/api/plant.md
          - FMI access: reference/api/fmi.md
          - Co-simulation loop: reference/api/loop.md
          - Runtime: reference/api/runtime.md
          - Tools: reference/api/tools.md
  - Design:
      - Plant model: design/plant-model.md
      - Controllers: design/controllers.md
      - The controller law in C: design/native-controller.md
      - Master: design/master.md
      - Isolation and the job runner: design/isolation.md
  - Results:
      - results/index.md
      - Loop delay: results/2026-12-13-loop-delay.md
      - C host exit: results/2026-12-13-c-host-exit.md
      - Engine model step time: results/2026-12-13-plant-step-time.md
      - Controller step time: results/2026-12-15-controller-step-time.md
      - PSSC+ tuning: results/2026-12-15-psscplus-tuning.md
      - Fault isolation cost: results/2026-12-15-isolation-cost.md
      - Fuzzing our FMUs: results/2026-12-15-fuzz-our-fmus.md
      - Memory over long runs: results/2026-12-15-memory.md
      - "Campaign: fig5 seeds": results/2026-12-15-campaign-fig5-seeds.md
      - Campaign throughput: results/2026-12-15-campaign-throughput.md
      - Mutation testing: results/2026-12-21-mutation-testing.md
      - Equivalent mutants: results/2026-12-21-equivalent-mutants.md
      - Test suite time: results/2026-12-21-test-suite-time.md
      - Bring your own engine: results/2026-12-22-own-engine.md
      - The paper's claims: results/2026-12-22-paper-claims.md
      - Native engine FMU: results/2026-12-22-native-engine.md
      - Native engine FMU speed: results/2026-12-22-native-engine-speed.md
      - "Mutation testing: the split controller": results/2026-12-22-mutation.md
      - "Controller step: cost of the split": results/2026-12-22-controller-split-cost.md
      - "Fig. 3 with preview": results/2026-12-22-fig3-preview.md
      - Native controller law: results/2026-12-22-native-controller-law.md
      - Native controller FMUs: results/2026-12-22-native-controller-fmus.md
      - Python FMU speed and run memory: results/2026-12-22-python-fmu-speed-memory.md
      - "ARX model: process noise": results/2026-12-22-arx-process-noise.md
      - Scenario levels: results/2026-12-22-scenario-levels.md
      - "Python path speed: PSSC+ step, FMU overhead": results/2026-12-22-python-path-speed.md
      - Native controllers in the tools: results/2026-12-22-native-controllers.md
      - Test suite time (2026-12-22): results/2026-12-22-test-suite-time.md
      - Closed-loop speed: results/2026-12-22-closed-loop-speed.md
  - Changelog: changelog.md
