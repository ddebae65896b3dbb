# Grid-size ablation of the paper (docs/reference.md, "The paper": K = 16 chosen; 64^3 better detail but too long a
# sequence, 8^3 too coarse): the `paper` VQUDF with K = 64 (262144 tokens per shape), for reconstruction.
# Starts from `paper`; the only difference is model.grid_size.
extends: paper
model:
  grid_size: 64             # [paper] the ablation's 64^3
