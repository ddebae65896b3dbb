# `cpu-small` with the two quantized levers that helped most in docs/vqudf_levers.md, for the quality benchmark
# on 2 CPU cores: FSQ tokens (8 x 5 x 5 x 5 = 1000 codes, nothing to collapse; it kept most of the continuous
# line's interior recall) and a convolutional upsampler in the decoder (each code unfolds into detail finer
# than its cell; the best quantized F-score). The token layout is cpu-small's (K = 8, 512 tokens), so the
# transformer, `encode`, `sample` and `complete` are unchanged; the vocabulary is 1000 instead of 64.
#   [levers]  chosen from the lever runs (docs/vqudf_levers.md), not from a paper
# About 1.8x the time per step of cpu-small (the upsampler).
extends: cpu-small
model:
  quantizer:
    kind: fsq               # [levers] finite scalar quantization
    levels: [8, 5, 5, 5]    # [levers] 4 values per token, 1000 codes
    codebook_size: 1000     # [levers] = the product of the levels (checked)
  decoder:
    upsample_channels: [32] # [levers] one 2x stage, 32 channels (K -> 2K - 1 nodes)
train:
  val_every: 500            # [toolkit] a validation of the quality set's 129 val cars takes ~14 s; 500 is the far-field bar's spacing
