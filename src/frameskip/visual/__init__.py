"""Visual features for VAC: decoding sampled frames and encoding them (optional extras)."""
