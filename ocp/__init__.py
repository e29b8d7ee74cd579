"""Optimal control: OCP descriptions, multiple-shooting transcription, solvers, NMPC (to come)."""
