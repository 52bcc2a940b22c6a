"""File formats (versioned, atomic, locked, carrying the model), spec files and
trajectory export. Neither plots nor computes."""
