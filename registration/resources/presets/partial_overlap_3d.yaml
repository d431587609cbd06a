# 3D scans with partial overlap (object scans, fragments): what it changes from the defaults is
# trimming to the 70 % closest pairs, a Cauchy kernel with a MAD scale, up to 100 iterations
# per level. Lengths (pyramid, gates, kernel floor) and whether free space applies come from the
# scene profile, at any scale.
variant: point_to_plane
trim_ratio: 0.7
kernel: cauchy
max_iterations: 100
# Its guesses may be far off: the first level is set for rotations up to 90 deg (the default assumes
# 30 for object scans): the identity between views 35-55 deg apart, measured on the Stanford scans.
init_uncertainty: [null, 90]
