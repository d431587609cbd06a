# point_to_plane with moving objects / partial overlap: what it changes from the defaults is light
# trimming (keep the 95 % closest pairs) and a Cauchy kernel. Heavier trimming (85 %) dropped the
# few along-street constraints (poles, car faces) of a simulated street canyon and left it
# degenerate along the street (flagged, 0.97 m off); 95 % keeps them. Lengths: from the scene.
variant: point_to_plane
trim_ratio: 0.95
kernel: cauchy
