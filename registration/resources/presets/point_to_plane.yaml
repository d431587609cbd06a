# Point-to-plane for 3D clouds with a Huber kernel (MAD scale): the 3D defaults, named. Every length
# -- the voxel pyramid, the gates, the kernel-scale floor, the tolerance -- comes from the clouds'
# scene profile (registration/scene/distances.py), at any scale.
variant: point_to_plane
kernel: huber
