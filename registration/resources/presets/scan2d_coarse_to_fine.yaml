# 2D scans with a large initial error: a stride pyramid with a wide gate first, then the
# recommended full-resolution run.
variant: point_to_line
kernel: cauchy
max_correspondence_distance: 0.5
pyramid:
  - {stride: 4, max_correspondence_distance: 2.0, max_iterations: 30}
  - {stride: 2, max_correspondence_distance: 1.0, max_iterations: 30}
