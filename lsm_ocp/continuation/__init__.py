"""Families in energy: the trace, its stepper, events, stop rules and recorder, `Family`,
branch switching and trees."""
