# VQUDF as the authors' released code sets it up (docs/reference.md, "The authors' code"; the release is incomplete
# and does not run as released, so this is the closest this model can come, not a reproduction). Starts from `paper`;
# every key below is a difference, tagged [authors] (their code) or [paper-kept] (what docs/reference.md records of
# their code does not say; the paper preset's value stays).
# What this model cannot express: the release cuts its tokens from a channel-first flattening of the feature
# grid (964 tokens per shape); here every grid node is one token (K^3 = 512 at K = 8).
extends: paper
model:
  input_resolution: 32      # [authors] the input grid is actually 32^3 (from 5000 points: prep preset `planes`-like)
  grid_size: 8              # [authors] features resampled to 8^3
  encoder:
    scales: [0, 1, 2, 3, 4] # [authors] encoder cut to 5 scales: 1+16+32+64+128 = 241 channels
  quantizer:
    codebook_size: 6144     # [authors] 6144 codes ...
    code_dim: 128           # [authors] ... of dim 128
loss:
  kind: l1                  # [authors] L1 on distances ...
  clamp: 0.1                # [authors] ... clamped at 0.1 ...
  reduction: sum            # [authors] ... summed over the points
