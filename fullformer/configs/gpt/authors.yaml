# The latent transformer as the authors' released code sets it up (docs/reference.md, "The authors' code").
# Starts from `paper`; every key below is a difference. With the `authors` VQUDF the token set gives 6144 codes and
# K = 8 (512 tokens): the release's channel-first 964-token cut cannot be expressed (see vqudf/authors.yaml).
# Sampling in the release uses top-k 100 and no KV cache: pass `fullformer sample --top-k 100` (the cache
# here changes speed, not the samples).
extends: paper
model:
  block_size: 1024          # [authors] GPT block 1024 (>= K^3 + 1 = 513 for their K = 8)
  n_embd: 1024              # [authors] n_embd 1024
  keep: 0.3                 # [authors] 30% of input tokens kept, 70% replaced by random codes in training
