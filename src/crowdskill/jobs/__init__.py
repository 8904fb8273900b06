"""The jobs behind ``crowdskill demo ...``: end-to-end runs that write reports and figures."""
