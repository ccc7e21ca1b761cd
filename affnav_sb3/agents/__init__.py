"""Reference agents: ``random`` (the paper's RANDOM), ``oracle`` (BFS to the nearest target place,
then Done) and ``forward`` (MoveAhead until blocked, then Done)."""

from __future__ import annotations

import numpy as np

from affnav_sb3.world.grid import ACTIONS

AGENTS = ("random", "oracle", "forward")


class RandomAgent:
    def __init__(self, seed: int = 0):
        self.rng = np.random.default_rng(seed)

    def act(self, obs, env) -> int:
        return int(self.rng.integers(len(ACTIONS)))


class OracleAgent:
    def act(self, obs, env) -> int:
        return env.unwrapped.oracle_action()


class ForwardAgent:
    def act(self, obs, env) -> int:
        u = env.unwrapped
        blocked = u.grid.transitions[u.state, 0] == u.state
        return ACTIONS.index("Done") if blocked else 0


def make_agent(name: str, seed: int = 0):
    """:raises ValueError: naming the valid agents."""
    table = {"random": lambda: RandomAgent(seed), "oracle": OracleAgent, "forward": ForwardAgent}
    if name not in table:
        raise ValueError(
            f"Unknown agent {name!r}; valid agents: {', '.join(AGENTS)} or a path "
            "to an SB3 model.zip"
        )
    return table[name]()
