"""One brake orbit: its layout and equations, the mode problem, `Mode`, verification,
multipliers, refinement and the direct solve. Does not step in energy."""
