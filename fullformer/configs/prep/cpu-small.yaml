# Small CPU preset (demo, tests): cars, 3000 points at 32^3, 3 x 20000 UDF queries.
name: cpu-small
synset: "02958343"
n_input_points: 3000
voxel_resolution: 32
sigmas: [0.08, 0.02, 0.003]
n_boundary_per_sigma: 20000
n_uniform: 20000 # uniform queries in the box with exact UDF (far-field check)
n_surface_points: 20000
n_fps: 2048
