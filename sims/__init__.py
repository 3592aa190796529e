"""Layer 2, simulation: the virtual prototype (pybullet physics, kinematic backend), scenarios, sweeps."""
