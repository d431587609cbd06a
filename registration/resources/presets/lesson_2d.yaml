# The lesson's example settings (icp-variants-lesson.txt, section 9): 60 iterations, tolerance 1e-8,
# reject distance 0.5, trim ratio 0.9, Huber 0.05 (a fixed scale).
variant: point_to_line
max_iterations: 60
cost_tolerance: 1.0e-8
max_correspondence_distance: 0.5
trim_ratio: 0.9
kernel: huber
kernel_scale: 0.05
