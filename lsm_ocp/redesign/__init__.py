"""Potentials redesigned by embedded parameter optimisation (`design`, `ModeTarget`,
`Design`). Named apart from the function `lsm_ocp.design`, which a subpackage of the same
name would shadow."""
