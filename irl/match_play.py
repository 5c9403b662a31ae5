"""Playing a match model's matches (:func:`irl.match_model.build_match_response`).

Match i is episode ``je[i]`` of design point ``jg[i]``, seeded as the response models'
episodes are, its six units at ``w[i]`` but its bot seats. :func:`play_batch` plays matches
side by side to their arenas' end; :func:`play_queue`, for matches without bots, through a
queue of arenas (:mod:`irl.episode_queue`), the next match starting the step the player's
unit is done. Both give the same returns, and any split of the matches does too, so
:func:`irl.processes.map_in_processes` can deal them out.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from irl.episode_queue import simulate_jobs
from irl.response.simulate import episode_seeds
from irl.rollouts import simulate_returns
from irl.trajectories import BotPolicy, EnvFactory, PolicyLike

__all__ = ["play_batch", "play_queue"]


def play_batch(policy: PolicyLike, env_factory: EnvFactory, bot: BotPolicy | None,
               seed: int, jg: np.ndarray, je: np.ndarray, w: np.ndarray, is_bot: np.ndarray,
               focal: np.ndarray, tick: Callable[[int], None] | None = None
               ) -> tuple[np.ndarray, int]:
    """One batch of a match model: match i is episode ``je[i]`` of design point ``jg[i]``,
    its units at ``w[i]`` (U, K) but the bot seats ``is_bot[i]``; returns the returns of
    each match's unit ``focal[i]`` (n, K) and the slot-steps played."""
    env = env_factory(len(jg))
    k = w.shape[-1]
    rows = np.flatnonzero(~is_bot.reshape(-1))
    res = simulate_returns(env, policy, w.reshape(-1, k)[rows], learner_rows=rows, episodes=1,
                           seed=episode_seeds(seed, list(zip(jg, je, strict=True))),
                           bot=bot)  # fmt: skip
    focal_rows = np.searchsorted(rows, np.arange(len(jg)) * w.shape[1] + focal)
    if tick is not None:
        tick(len(jg))
    return res.returns[focal_rows, 0], res.env_steps * len(jg)


def play_queue(policy: PolicyLike, env_factory: EnvFactory, bot: BotPolicy | None,
               seed: int, arenas: int, jg: np.ndarray, je: np.ndarray, w: np.ndarray,
               is_bot: np.ndarray, focal: np.ndarray,
               tick: Callable[[int], None] | None = None) -> tuple[np.ndarray, int]:
    """:func:`play_batch` for matches without bots, through a queue of ``arenas`` arenas."""
    env = env_factory(min(arenas, len(jg)))
    res = simulate_jobs(env, policy, w, episode_seeds(seed, list(zip(jg, je, strict=True))),
                        learner_units=range(w.shape[1]), focal=focal, tick=tick)  # fmt: skip
    return res.returns[:, 0], res.env_steps * env.num_slots
