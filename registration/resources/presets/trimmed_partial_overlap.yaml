# Partial overlap and outliers (2D scans): what it changes from the defaults is trimmed ICP keeping
# the 70 % closest pairs, with a Welsch kernel on what is left, and up to 80 iterations. Trimmed
# point-to-point with a fixed ratio has a spurious minimum on full overlap (it keeps a
# self-consistent 70 % subset and stops 5 cm off on our room test); point-to-line does not.
variant: point_to_line
trim_ratio: 0.7
kernel: welsch
max_iterations: 80
