"""The policy side the agents share: GCBC's protocol (``set_goal``, ``reset``,
``__call__(state, t) -> control``) over a PyTorch network of standardised inputs."""
from __future__ import annotations

import numpy as np

from ..baselines import GoalConditionedBC, goal_state


class TorchGoalPolicy(GoalConditionedBC):
    """A trained agent's acting part: ``model_`` maps standardised (state features, goal
    features) rows (``mean_``, ``std_``: the training data's,
    :class:`~crowdskill.agents.data.GoalData`) to controls; the control is clipped to
    the control space, as OGBench clips its actions."""

    def set_goal(self, goal):
        """The goal itself, as OGBench's agents are given it: a state, or a region's
        centre (a circle's centre; the cube's target), not the mean of the data's states
        inside it that scikit-learn's GCBC takes."""
        self._g = self._goal_features(goal_state(self.space, goal))

    def check_goal_dims(self):
        """Refuse goal dimensions that are not the space's, naming them."""
        unknown = sorted(set(self.goal_dims or ()) - set(self.space.names))
        if unknown:
            raise ValueError(f"goal_dims {unknown} are not state dimensions of this space "
                             f"({', '.join(self.space.names)})")

    def inputs(self, states, goal_states):
        """Standardised network inputs (N, F + G) for states and goal states (N, D)."""
        S, G = np.atleast_2d(states), np.atleast_2d(goal_states)
        return (np.hstack([self.features_(S), self._goal_features(G)]) - self.mean_) / self.std_

    def __call__(self, state, t=0.0):
        import torch
        x = np.hstack([self.features_(state).reshape(-1), np.reshape(self._g, -1)])
        x = (x - self.mean_) / self.std_
        with torch.inference_mode():
            u = self.model_(torch.as_tensor(x, dtype=torch.float32)[None])[0].numpy()
        return np.clip(u.astype(np.float64), self.controls.low, self.controls.high)
