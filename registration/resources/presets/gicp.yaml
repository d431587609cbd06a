# Generalized-ICP (Segal et al. 2009) with plane-regularised covariances: what it changes from the
# defaults is the variant (its own recommended options: no robust kernel). The covariances take the
# neighbourhoods of preprocess.neighbours (7 on voxel levels, 15 on full-resolution 3D levels, where
# a spinning LiDAR's nearest points lie along its ring: a fixed 10 left the simulated street 4 cm
# off at full resolution). Lengths: from the scene.
variant: gicp
