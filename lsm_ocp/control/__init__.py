"""Control of the real robot (the model plus damping and a joint torque) along a mode:
`regulation` (lsm_ocp.regulate, Regulation), `reference` (the periodic references and
the nearest point of an orbit), `terms` (the model's M, C qdot + grad V, H as one
CasADi call)."""
