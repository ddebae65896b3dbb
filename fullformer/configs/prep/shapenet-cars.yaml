# ShapeNet Cars (paper table): all ShapeNetCore v2 cars; input 10000 points at 256^3.
name: shapenet-cars
synset: "02958343"
n_input_points: 10000
voxel_resolution: 256
sigmas: [0.08, 0.02, 0.003]
n_boundary_per_sigma: 100000
n_uniform: 100000 # uniform queries in the box with exact UDF (far-field check)
n_surface_points: 100000
n_fps: 2048
