variant: point_to_plane
trim_ratio: 1.5
