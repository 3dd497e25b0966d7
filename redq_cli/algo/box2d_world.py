"""BipedalWalker episodes that do not depend on the episodes before them.

Gymnasium's BipedalWalker builds one Box2D world in its constructor and reuses it for every episode.
The world keeps its contact and broad-phase state across `reset`, so after a few episodes the same
seed and the same actions no longer give the same trajectory as in a new env. That breaks two
promises: a resume replays the interrupted episode in a new env (`Trainer.replay_partial_episode`)
and must land on the saved state, and an evaluation or render of a policy must not depend on what
the env ran before it. LunarLander's reset does not show the effect (tests/test_envs.py checks
both), so only BipedalWalker is wrapped.
"""

from __future__ import annotations

import Box2D
import gymnasium as gym


class FreshWorldPerEpisode(gym.Wrapper):
    """Give every episode a new Box2D world, as the env's constructor does (default gravity)."""

    def reset(self, **kwargs):
        walker = self.env.unwrapped
        # the old world's bodies, while they still belong to it; the env's own reset then finds none
        walker._destroy()
        walker.world = Box2D.b2World()
        return self.env.reset(**kwargs)
