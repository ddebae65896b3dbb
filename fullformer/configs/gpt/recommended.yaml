# The latent transformer as recommended here: the paper's architecture, trained with the settings the
# GPT recipes it descends from use (nanoGPT / taming). Starts from `paper`; every key below is a difference.
# Not measured at this scale yet (no GPU in the sessions that wrote it).
#   [unmeasured choice] ours, not yet measured   [nanoGPT] nanoGPT's setting
extends: paper
train:
  lr: 1.0e-4                # [unmeasured choice] 4.5e-6 is taming's *base* rate, which taming multiplies by
                            # batch x GPUs; used unscaled at batch 1 it learns very slowly
  grad_clip: 1.0            # [nanoGPT] clip the global grad norm at 1
  weight_decay: 0.0         # [paper] Adam (no weight decay)
