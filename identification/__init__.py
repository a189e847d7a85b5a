"""Laser-and-target identification of parallel robots: campaigns, stages, solver, command line."""
