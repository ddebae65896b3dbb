# `cpu-fsq-up` for the issue's full VQUDF budget (60 min on 2 CPU cores): a step budget of 15000 steps (about
# 55 min at 4.6 steps/s with validation) and the learning rate decayed by a half cosine to 5% of 1e-3 over
# those steps, so the last steps fine-tune at a low rate instead of stopping mid-stride at 1e-3.
#   [levers]   as in cpu-fsq-up (chosen from the lever runs, docs/vqudf_levers.md), not from a paper
#   [schedule] a step-budgeted cosine decay: a standard training practice, judged in the quality benchmark
#              (docs/vqudf_levers.md, "cpu-fsq-up-long"), not taken from the paper (which states none)
extends: cpu-fsq-up
train:
  max_steps: 15000          # [schedule] the step budget the cosine runs over (a minutes cap that stops it early leaves the lr high)
  lr_schedule: cosine       # [schedule]
  lr_final: 0.05            # [schedule] the last step at 5e-5
