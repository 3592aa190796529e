"""Layer 2, simulation: the virtual prototype (pybullet physics, kinematic backend), scenarios, sweeps."""

import workbench  # noqa: F401 - first: it pins numpy's math kernels before numpy loads (docs/decisions.md 43)
