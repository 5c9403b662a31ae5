"""SuperSuit's vector-env path for the arena (PettingZoo's SB3 tutorial), with one fix.

The path a PettingZoo user tries first is ::

    env = supersuit.black_death_v3(arena.parallel_env())
    venv = supersuit.pettingzoo_env_to_vec_env_v1(env)
    venv = supersuit.concat_vec_envs_v1(venv, 2, num_cpus=0, base_class="stable_baselines3")

and it works on the arena (the env pickles, see :class:`arena.ArenaParallelEnv`) except for
a bug of SuperSuit 3.11.0's ``black_death_v3``: it ends the episode only when every agent is
terminated *and* truncated (``terms & truncs``), so an episode that ends by truncation (every
arena episode at ``max_cycles``) never ends for the vector env, which then steps a finished
env. :func:`black_death` is the same wrapper with the episode ending when every agent is
terminated *or* truncated, as fixed upstream after 3.11.0 (it needs only PettingZoo);
:func:`sb3_vec_env` is the whole path in one call. SuperSuit is imported inside that function
only (``pip install 'crlirl[mo]'``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.wrappers import BaseParallelWrapper

from arena.pettingzoo_env import parallel_env


def _supersuit():
    try:
        import supersuit
    except ImportError as e:  # pragma: no cover - exercised only without the extra
        raise ImportError("arena.supersuit_compat.sb3_vec_env needs SuperSuit: pip install "
                          "'crlirl[mo]' (or pip install 'supersuit>=3.9,<3.12')") from e
    return supersuit


class BlackDeath(BaseParallelWrapper):
    """SuperSuit's ``black_death_v3`` for a ParallelEnv, ending episodes on truncation too.

    Dead agents keep reading zero observations, zero rewards and empty infos until the
    episode ends, as in SuperSuit; the episode ends (every agent done, ``agents`` empty) in
    the step where every remaining agent is terminated or truncated. Box observations only.
    """

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self.agents = list(self.env.agents)
        for a in self.agents:
            if not isinstance(self.observation_space(a), spaces.Box):
                raise ValueError(f"black death needs Box observations; {a!r} has "
                                 f"{self.observation_space(a)}")
        return obs, infos

    def step(self, actions: dict[str, Any]):
        live = {a: actions[a] for a in self.env.agents}
        obss, rews, terms, truncs, infos = self.env.step(live)
        gone = [a for a in self.agents if a not in obss]
        done = all(terms[a] or truncs[a] for a in terms)
        obs = {**{a: np.zeros_like(self.observation_space(a).low) for a in gone}, **obss}
        rewards = {**dict.fromkeys(gone, 0.0), **rews}
        infos = {**{a: {} for a in gone}, **infos}
        dones = dict.fromkeys(self.agents, done)
        if done:
            self.agents = []
        return obs, rewards, dones, dict(dones), infos


def black_death(env: Any) -> BlackDeath:
    """The arena (or any ParallelEnv) with dead agents kept in, as :class:`BlackDeath`."""
    return BlackDeath(env)


def sb3_vec_env(num_copies: int = 2, num_cpus: int = 0, **env_kwargs: Any) -> Any:
    """``num_copies`` arenas x 6 units as one Stable-Baselines3 VecEnv, through SuperSuit.

    The tutorial path (``pettingzoo_env_to_vec_env_v1``, ``concat_vec_envs_v1(...,
    base_class="stable_baselines3")``) over :func:`black_death` of
    ``arena.parallel_env(**env_kwargs)``; every unit is one row (``num_envs = 6 *
    num_copies``). It also mends a second gap of SuperSuit 3.11.0 with SB3 2.x: SuperSuit's
    SB3 wrapper forwards ``seed()`` (which ``PPO(seed=...)`` calls) to a vector env that has
    none. Here ``seed(s)`` seeds the next ``reset()`` (copy ``i`` gets ``s + i``), as SB3's own
    VecEnvs do, so ``PPO(..., seed=s)`` plays seeded episodes.

    Every row is one of SB3's envs, so PPO's ``n_steps`` (2048 by default) counts per row: a
    rollout of its defaults on 2 copies is 12 x 2048 = 24,576 steps, trained 10 epochs in
    batches of 64. For a short run, size ``n_steps`` and ``batch_size`` to the rows, e.g.
    ``PPO("MlpPolicy", sb3_vec_env(2), n_steps=128, batch_size=384)`` (1,536 steps a rollout);
    on a CPU shared with other jobs, ``torch.set_num_threads(1)`` keeps torch to one core.
    """
    supersuit = _supersuit()
    from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

    class SeededSB3VecEnv(SB3VecEnvWrapper):
        _next_seed: int | None = None

        def seed(self, seed: int | None = None) -> list[int | None]:
            self._next_seed = seed
            return [None if seed is None else seed + i for i in range(num_copies)]

        def reset(self, seed: int | None = None, options: dict | None = None):
            seed = self._next_seed if seed is None else seed
            self._next_seed = None
            observations, self.reset_infos = self.venv.reset(seed=seed, options=options)
            return observations

    venv = supersuit.pettingzoo_env_to_vec_env_v1(black_death(parallel_env(**env_kwargs)))
    venv = supersuit.concat_vec_envs_v1(venv, num_copies, num_cpus=num_cpus,
                                        base_class="gymnasium")
    return SeededSB3VecEnv(venv)
