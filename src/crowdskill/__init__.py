"""crowdskill: robots learning physical skills from a crowd of mentors.

Data flow: demonstrations -> cells (:mod:`crowdskill.cells`, :mod:`crowdskill.index`)
-> routes -> controls.
"""
__version__ = "0.1.0"
