# Full Cars (FullFormer paper): ShapeNetCore v2 cars with interiors; input 10000 points at 256^3.
name: full-cars
synset: "02958343"
n_input_points: 10000
voxel_resolution: 256
sigmas: [0.08, 0.02, 0.003]      # boundary-sample noise std devs, frame units (NDF)
n_boundary_per_sigma: 100000      # query points per sigma, each with its exact UDF
n_uniform: 100000 # uniform queries in the box with exact UDF (far-field check)
n_surface_points: 100000          # dense surface samples for evaluation
n_fps: 2048                       # farthest-point subset used by the metrics
