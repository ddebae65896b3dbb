# ShapeNet Planes (paper table): input 5000 points at 32^3.
name: planes
synset: "02691156"
n_input_points: 5000
voxel_resolution: 32
sigmas: [0.08, 0.02, 0.003]
n_boundary_per_sigma: 100000
n_uniform: 100000 # uniform queries in the box with exact UDF (far-field check)
n_surface_points: 100000
n_fps: 2048
