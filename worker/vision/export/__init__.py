"""Results a studio keeps (issue 6): tracks.json + surfaces.npz, result.glb, BVH, label maps."""
