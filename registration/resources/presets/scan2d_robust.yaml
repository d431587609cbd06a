# The recommended 2D laser configuration (measured on the ACES relations, see README): point-to-line
# on kd-tree matches, Cauchy IRLS with a MAD-estimated scale -- the 2D defaults, named. The gate,
# the kernel-scale floor and the tolerance come from the scans' scene profile.
variant: point_to_line
correspondence: kdtree
kernel: cauchy
normals: auto
max_iterations: 50
