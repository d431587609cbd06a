# 2D scans with a large initial error: what it changes from the defaults is a stride pyramid (every
# 4th, then every 2nd beam) before the full-resolution run; each level's gate grows with its stride
# from the scene-derived one.
variant: point_to_line
kernel: cauchy
pyramid:
  - {stride: 4, max_iterations: 30}
  - {stride: 2, max_iterations: 30}
