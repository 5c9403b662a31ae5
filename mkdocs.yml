site_name: crlirl
site_description: Contextual policies for inverse RL on player populations
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
    - search.highlight
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            heading_level: 2
            members_order: source
            filters: ["!^_"]
nav:
  - Home: index.md
  - Quickstarts: quickstart.md
  - Install and the main job: install.md
  - Guide:
      - The arena: arena.md
      - Training a contextual policy: training.md
      - Inferring your players: inference.md
      - Amortised IRL and intervals: amortised.md
      - Players among players: matches.md
      - Bring your own game: your-game.md
      - Replays: replays.md
      - Scale-out on Ray: scale-out.md
  - Reference:
      - File formats: formats.md
      - Faults, and what happens: faults.md
      - Architecture: architecture.md
      - arena: reference/arena.md
      - selfplay: reference/selfplay.md
      - irl: reference/irl.md
      - replays: reference/replays.md
  - Results: results.md
validation:
  anchors: warn
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
