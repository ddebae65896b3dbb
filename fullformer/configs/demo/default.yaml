# `fullformer demo` default: finishes in ~15 minutes on 2 CPU cores.
seed: 0
n_cars: 80
filter_backend: blender
filter_points: 10000
filter_min_interior_ratio: 0.03
workers: 2
prep_preset: cpu-small
vqudf_preset: cpu-small
gpt_preset: cpu-small
vqudf_minutes: 5.0
gpt_minutes: 2.5
n_reconstructions: 2
n_samples: 8
sample_points: 20000
eval_points: 2048
reference_split: test
extract_max_rounds: 20
