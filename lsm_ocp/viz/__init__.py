"""Figures and animations from values."""
