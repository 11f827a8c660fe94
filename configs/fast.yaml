# Quicker, coarser processing for a first look between dives: no bundle adjustment, fewer loop-closure rounds,
# 2 cm voxels, 1 cm orthomosaic. `seafloor process DIVE --preset fast`.
stereo:
  loops:
    max_iterations: 2
  bundle:
    enabled: false
mesh:
  voxel_size_m: 0.02
  sdf_trunc_m: 0.08
  ortho_resolution_m: 0.01
  bathymetry_resolution_m: 0.1
