"""The model: `MechanicalSystem`, the library of example systems, URDF models and the
linear analysis (`Report`). Knows nothing of collocation or continuation."""
