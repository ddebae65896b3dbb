# The paper's VQUDF for ShapeNet planes (docs/reference.md, "The paper": 5000 points at 32^3; prep preset `planes`).
# Starts from `paper`; the only difference: the cache must hold 32^3 grids (checked before training).
extends: paper
model:
  input_resolution: 32      # [paper] planes 32^3
