"""Stage 3, triplets: poses and baselines sampled around a fitted scene, (left, center, right)
views rendered there, gated, and turned into buffer records by a scene worker."""
