"""Demonstrations: the timed (state, control) sequences mentors send, and their formats."""
from .demonstration import (Demonstration, DemonstrationError, OUTCOMES, SOURCES,
                            validated_all)

__all__ = ["Demonstration", "DemonstrationError", "OUTCOMES", "SOURCES", "validated_all"]
