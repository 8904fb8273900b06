"""Reproducible benchmarks behind ``crowdskill bench ...``."""
