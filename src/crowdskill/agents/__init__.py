"""Learned goal-conditioned agents at OGBench's reference scale, on PyTorch (CPU): one file
an algorithm, its hyperparameters in a ``CONFIG`` beside it (OGBench's ``impls/agents``).

They are baselines beside crowdskill, so they see what crowdskill sees: the task's state
(encoded as :class:`crowdskill.baselines.Features` does) and the goal in the task's goal
dimensions. PyTorch is an optional dependency (``requirements-agents.txt``): nothing else
in crowdskill imports it.
"""
