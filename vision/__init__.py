"""Omnidirectional vision: catadioptric camera models, epipolar geometry on the sphere,
features, frame sources and the vision process."""
