"""Admission and retention: which demonstrations are routed, which segments stay.

A policy is an object with ``routes(demo) -> bool`` (does this accepted demonstration's
data join the routing graph, or is it only logged?) and ``rank(segment) -> tuple``
(of two segments competing for room on a full edge, the lower-ranked one is dropped).
The library takes one (``KnowledgeLibrary(..., policy=...)``); the raw log keeps every
accepted demonstration whatever the policy says.
"""
from __future__ import annotations

SELF_PRACTICE = "self-practice"


class CrowdPolicy:
    """People's demonstrations, successful or not, are routed; the robot's own failed
    attempts are logged, not routed: they replay what the library already made the robot
    do, and routing through them teaches the failure (docs/design.md, "Library").

    Rank: a person's segment before the robot's, then a successful demonstration's,
    then the faster, then the newer. People first: the robot's successes replay what the
    library already held, and ranked above the crowd's failed demonstrations they
    evicted the partial skills other routes stitch (practice rounds that lowered the
    bottle's score, docs/design.md, "Practice").
    """

    def routes(self, demo):
        return not (demo.source == SELF_PRACTICE and demo.outcome == "failure")

    def rank(self, s):
        return (s.source != SELF_PRACTICE, s.outcome == "success", -round(s.duration, 9), s.id)

    def __repr__(self):
        return "CrowdPolicy()"
