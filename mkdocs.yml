site_name: sgdisc
site_description: Differentiable JAX pipeline for self-gravitating protostellar discs
docs_dir: docs
site_dir: build/site
strict: true
nav:
  - Home: index.md
  - Quickstart: quickstart.md
  - Conventions: conventions.md
  - Stages:
      - Disc (Q = 2 solver): disc.md
      - Structure and dust: structure.md
      - Radiative transfer: rt.md
      - ALMA observation: observe.md
  - Detectability: detect.md
  - Parameter scans: scan.md
  - Accuracy and speed: accuracy_speed.md
