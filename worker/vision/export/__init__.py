"""Results a studio keeps: tracks.json + surfaces.npz, result.glb, BVH, label maps."""
