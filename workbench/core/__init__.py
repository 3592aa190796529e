"""Layer 1, the core: the shared vocabulary every stage and app speaks (no pybullet, no torch)."""
