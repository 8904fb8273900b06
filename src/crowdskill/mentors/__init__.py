"""Simulated mentors: scripted, imperfect crowds that produce demonstrations."""
