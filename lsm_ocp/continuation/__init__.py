"""Families in energy: the trace with its typed state and options, its stepper, events,
stop rules and recorder, `Family`, branch switching and trees."""
