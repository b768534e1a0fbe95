# The documentation site: `mkdocs build --strict` (tests/test_docs_site.py builds it and renders
# its home page in headless Chromium). The README, MODEL_CARD.md and CHANGELOG.md are the
# pages at the top; docs/site_hook.py brings them (and the .proto) in with their links fixed.
site_name: Dream2Reward
site_description: A reward-model inference server for robot learning
docs_dir: docs
site_dir: site
theme:
  name: material
  features: [navigation.sections, content.code.copy]
hooks: [docs/site_hook.py]
exclude_docs: |
  /*
  !/index.md
  !/model-card.md
  !/changelog.md
  !/guide/
  !/reference/
  !/architecture.md
  !/scale-out.md
nav:
  - Home: index.md
  - Guides:
      - RL researchers: guide/rl.md
      - Labelling and training: guide/labelling.md
      - Operations: guide/operations.md
  - Reference:
      - Python client: reference/client.md
      - Server and model: reference/server.md
      - Wire format (proto): reference/proto.md
  - Model card: model-card.md
  - Architecture: architecture.md
  - Scaling out: scale-out.md
  - Changelog: changelog.md
markdown_extensions: [tables, admonition, pymdownx.superfences, pymdownx.highlight]
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [client, server]
          options:
            show_source: false
            members_order: source
            show_if_no_docstring: false
validation:
  nav:
    omitted_files: warn
  links:
    not_found: warn
    anchors: info
    unrecognized_links: info
