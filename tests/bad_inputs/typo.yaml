variant: point_to_plane
max_iteratons: 30
