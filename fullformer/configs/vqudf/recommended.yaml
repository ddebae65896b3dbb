# VQUDF as recommended for real training with this toolkit: the paper's model (K = 16, 8192 x 512 codes,
# squared UDF error) with the measures public code uses against slow training and codebook collapse.
# Starts from `paper`; every key below is a difference, with where it comes from. Measured here: nothing
# at this scale yet (no GPU in the sessions that wrote it); the sources are REFERENCE.md sections 3-4.
extends: paper
model:
  quantizer:
    beta: 0.25              # [VQ-VAE / taming] commitment weight 0.25 on the encoder term (REFERENCE.md 4)
    init: kmeans            # [REFERENCE.md 4] k-means initialisation of the codebook ...
    init_vectors: 16384     # ... from 2 x codebook_size encoder outputs gathered over several batches
    init_max_batches: 64    #     (at batch 1 and K = 16: 4 batches of 4096)
    kmeans_iters: 10
    restart_dead: true      # [REFERENCE.md 4] restart codes unused for 100 steps from recent encoder outputs
    restart_every: 100
    dead_threshold: 1.0
    buffer_size: 16384
  decoder:
    relu_passthrough_grad: true  # [toolkit] gradient passes the output ReLU while training: no dead start
data:
  uniform_fraction: 0.1     # [toolkit, issue 19] 10% of the queries uniform in the box: trains the far field
                            # (NDF's sigmas leave most of the box without a query; see docs/farfield.md)
train:
  lr: 1.0e-4                # [NDF users, REFERENCE.md 3] lr 1e-4 works far better than 1e-6
  grad_clip: 1.0            # [standard] clip the global grad norm at 1 (a guard for lr 1e-4 at batch 1)
