# Textbook 2D settings (the worked example of the ICP-variants course this project started from):
# 60 iterations, tolerance 1e-8, reject distance 0.5, trim ratio 0.9, Huber with a fixed scale 0.05.
# The one preset with absolute lengths: they are the lesson's own numbers, for its 300-point curve
# (units of the lesson's example), kept to reproduce it; every other preset takes them from the scene.
variant: point_to_line
max_iterations: 60
cost_tolerance: 1.0e-8
max_correspondence_distance: 0.5
trim_ratio: 0.9
kernel: huber
kernel_scale: 0.05
