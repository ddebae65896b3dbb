# VQUDF as recommended for real training with this toolkit: the paper's model (K = 16, 8192 x 512 codes,
# squared UDF error) with the measures public code uses against slow training and codebook collapse.
# Starts from `paper`; every key below is a difference, with where it comes from. Measured here: nothing
# at this scale yet (no GPU in the sessions that wrote it); the sources: docs/reference.md (NDF, token models).
#   [VQ-VAE / taming] [public VQ code] what public vector-quantization code does   [NDF users] their reports
extends: paper
model:
  quantizer:
    beta: 0.25              # [VQ-VAE / taming] commitment weight 0.25 on the encoder term
    init: kmeans            # [public VQ code] k-means initialisation of the codebook ...
    init_vectors: 16384     # [public VQ code] ... from 2 x codebook_size encoder outputs gathered over several batches
    init_max_batches: 64    # [toolkit] (at batch 1 and K = 16: 4 batches of 4096)
    kmeans_iters: 10        # [public VQ code]
    restart_dead: true      # [public VQ code] restart codes unused for 100 steps from recent encoder outputs
    restart_every: 100      # [public VQ code]
    dead_threshold: 1.0     # [public VQ code]
    buffer_size: 16384      # [public VQ code] recent encoder outputs for init and restarts
  decoder:
    relu_passthrough_grad: true  # [toolkit] gradient passes the output ReLU while training: no dead start
data:
  uniform_fraction: 0.1     # [toolkit] 10% of the queries uniform in the box: trains the far field
                            # (NDF's sigmas leave most of the box without a query; see docs/farfield.md)
train:
  lr: 1.0e-4                # [NDF users] lr 1e-4 works far better than 1e-6
  grad_clip: 1.0            # [standard] clip the global grad norm at 1 (a guard for lr 1e-4 at batch 1)
