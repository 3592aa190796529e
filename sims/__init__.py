"""Layer 2, simulation: the virtual prototype and closed-loop episodes (kinematic backend for now)."""
