# A shortened demo for the end-to-end test: same stages, fewer cars, 100 VQUDF and 40 transformer steps (the minute
# budgets are only a safety cap, so the step count -- and the test -- does not depend on machine speed).
seed: 0
n_cars: 40  # about a third are glazed cabin cars the filter keeps
filter_backend: blender
filter_points: 3000
filter_min_interior_ratio: 0.03
workers: 2
prep_preset: cpu-small
vqudf_preset: cpu-small
gpt_preset: cpu-small
vqudf_minutes: 3.0
gpt_minutes: 2.0
vqudf_max_steps: 100
gpt_max_steps: 40
n_reconstructions: 1
n_samples: 2
sample_points: 3000
eval_points: 2048
reference_split: test+val
extract_max_rounds: 6
mesh_resolution: 64
figure_size: [320, 240]
