# The paper's VQUDF for ShapeNet chairs (docs/reference.md, "The paper": 4000 points at 32^3; prep preset `chairs`).
# Starts from `paper`; the only difference: the cache must hold 32^3 grids (checked before training).
extends: paper
model:
  input_resolution: 32      # [paper] chairs 32^3
