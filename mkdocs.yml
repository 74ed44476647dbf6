# The documentation site: the algorithm and results pages in docs/, and an API reference built
# from the docstrings (mkdocstrings). Build it with `mkdocs build --strict` (pip install ".[docs]"):
# strict mode turns every warning (a broken link, a docstring that does not match its signature)
# into an error.
site_name: mlmdp-marl
site_description: Hierarchical RL with multitask linearly-solvable MDPs, grown online, and PettingZoo foraging with a shared task library
docs_dir: docs
site_dir: build/site  # build/ is git-ignored
strict: true
theme:
  name: readthedocs
  navigation_depth: 3
# docs/scripts/*.py and docs/matlab_comparison.py are scripts, not pages
exclude_docs: |
  *.py
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - The algorithm: algorithm.md
  - Decisions: DECISIONS.md
  - Results: RESULTS.md
  - Stuck foragers (issue 14): issue14.md
  - Q-learning baselines: RESULTS_baselines.md
  - MATLAB comparison: matlab_comparison.md
  - API reference:
      - Overview: api/index.md
      - LMDP core: api/core.md
      - Multitask LMDPs and Z-learning: api/multitask.md
      - Offline hierarchy and NMF: api/hierarchy.md
      - Online hierarchy: api/online.md
      - Foragers: api/agents.md
      - Shared library: api/shared_library.md
      - Environments: api/envs.md
      - Experiments: api/experiments.md
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/api/sphinx_roles.py:SphinxRoles
            docstring_style: google
            docstring_section_style: list
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            show_if_no_docstring: false
            docstring_options:
              # types come from the signatures; numba kernels and tuple returns carry none
              warn_missing_types: false
              # a documented parameter the signature lacks is an error
              warn_unknown_params: true
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - admonition
