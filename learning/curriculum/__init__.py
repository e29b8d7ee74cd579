"""Curriculum learning (thesis Ch. 6): task families, switching strategies and Algorithm 3."""
