"""Psychophysics protocols as pure state machines, their runner, and the analysis."""
