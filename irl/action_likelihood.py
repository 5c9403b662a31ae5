"""The likelihood of players' own actions under the policy, as a function of their w.

:mod:`irl.action_read` maximises it; these classes hold a set of players' scored steps and
give every player's log likelihood at their own w (``log_lik``), and the action test's
statistic there (``z``: N(0, 1) for a player who is the policy; :mod:`irl.policy_fit`).

* :class:`CategoricalSteps`: a categorical policy's never-masked components (in the arena:
  move, rotate, chase), at a rate of uniformly random actions (0: the policy itself).
* :class:`GaussianSteps`: a diagonal Gaussian policy over a box. A recording may hold the
  policy's samples (our rollouts: some lie outside the box, which the env clips) or what the
  env took (a log: clipped). The first are scored by the Gaussian density; in the second an
  action on an edge of the box stands for every sample beyond it, and is scored by that
  probability (a censored Gaussian), so both are exact. A log with some action outside the
  box is the first kind, any other the second.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from irl.policy_fit import scored_components, step_terms
from irl.trajectories import Trajectories
from selfplay.gaussian_policy import GaussianActorCritic

__all__ = ["CategoricalSteps", "GaussianSteps", "action_steps"]

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def _player_steps(demos: Trajectories, users: np.ndarray) -> tuple[np.ndarray, ...]:
    """(episode, step, owner row) of every valid step of ``users``."""
    row = {int(u): j for j, u in enumerate(users)}
    ep, t = np.nonzero(demos.valid() & np.isin(demos.users, users)[:, None])
    return ep, t, np.array([row[int(u)] for u in demos.users[ep]], np.int64)


class _Steps:
    """What both kinds share: the steps in chunks, each player's step count, and the sums."""

    players: int
    parts: list

    def _setup(self, demos: Trajectories, users: np.ndarray, chunk: int, make: Any) -> None:
        ep, t, owner = _player_steps(demos, users)
        self.players = len(users)
        self.steps = np.bincount(owner, minlength=len(users)).astype(np.float64)
        with torch.no_grad():
            self.parts = [make(ep[i:i + chunk], t[i:i + chunk], owner[i:i + chunk])
                          for i in range(0, len(ep), chunk)]

    def log_lik(self, w: np.ndarray, rates: np.ndarray, only: np.ndarray | None = None
                ) -> np.ndarray:
        """(P,) each player's log likelihood of their scored actions at their own row of
        ``w`` (P, K) and random-action rate (``only``: of these players, 0 for the rest)."""
        out = np.zeros(self.players)
        with torch.no_grad():
            for part in self.parts:
                o = part[-1]
                rows = None if only is None or only[o].all() else np.flatnonzero(only[o])
                if rows is not None and not len(rows):
                    continue
                step, o = self._log_q(part, w, rates, rows)
                np.add.at(out, o, step.numpy())
        return out

    def z(self, w: np.ndarray, rates: np.ndarray) -> np.ndarray:
        """(P,) the action test's statistic at each player's w and rate."""
        d = np.zeros(self.players)
        var = np.zeros_like(d)
        with torch.no_grad():
            for part in self.parts:
                o = part[-1]
                for rate in np.unique(rates[o]):
                    sel = np.flatnonzero(rates[o] == rate)
                    dj, vj = self._terms(part, w, float(rate), sel)
                    np.add.at(d, o[sel], dj.numpy())
                    np.add.at(var, o[sel], vj.numpy())
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(var > 0, d / np.sqrt(var), 0.0)

    def _log_q(self, part: tuple, w: np.ndarray, rates: np.ndarray, rows: np.ndarray | None
               ) -> tuple[torch.Tensor, np.ndarray]:
        raise NotImplementedError

    def _terms(self, part: tuple, w: np.ndarray, rate: float, sel: np.ndarray
               ) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError


class CategoricalSteps(_Steps):
    """A categorical policy's scored steps, the observations' share of its first layer
    computed once per chunk."""

    def __init__(self, module: Any, demos: Trajectories, users: np.ndarray, chunk: int):
        self.comps = list(scored_components(demos.metadata.get("env_config"),
                                            len(module.action_nvec)))

        def make(e: np.ndarray, s: np.ndarray, o: np.ndarray) -> tuple:
            obs = torch.as_tensor(demos.obs[e, s], dtype=torch.float32)
            chosen = torch.as_tensor(demos.actions[e, s][:, self.comps], dtype=torch.long)
            return module.log_probs_over_w(obs, self.comps), chosen, o

        self._setup(demos, users, chunk, make)

    def _log_q(self, part: tuple, w: np.ndarray, rates: np.ndarray, rows: np.ndarray | None
               ) -> tuple[torch.Tensor, np.ndarray]:
        at, chosen, o = part
        lps = at(torch.as_tensor(w[o], dtype=torch.float32), rows)
        if rows is not None:
            chosen, o = chosen[torch.as_tensor(rows)], o[rows]
        step = sum(lp.gather(-1, chosen[:, i:i + 1]).squeeze(-1)
                   for i, lp in enumerate(lps)).double()
        rate = torch.as_tensor(rates[o], dtype=torch.float64)
        if (rate > 0).any():  # a uniformly random action replaces all components
            joint = math.log(math.prod(lp.shape[1] for lp in lps))
            mixed = torch.logaddexp(step + torch.log1p(-rate), torch.log(rate) - joint)
            step = torch.where(rate > 0, mixed, step)
        return step, o

    def _terms(self, part: tuple, w: np.ndarray, rate: float, sel: np.ndarray
               ) -> tuple[torch.Tensor, torch.Tensor]:
        at, chosen, o = part
        lps = at(torch.as_tensor(w[o], dtype=torch.float32), sel)
        return step_terms(lps, chosen[torch.as_tensor(sel)], rate)


class GaussianSteps(_Steps):
    """A diagonal Gaussian policy's steps (every component), censored at the box's edges
    where the recording was clipped (see the module)."""

    def __init__(self, module: GaussianActorCritic, demos: Trajectories, users: np.ndarray,
                 chunk: int):
        self.module = module
        low = torch.as_tensor(module.action_box.low, dtype=torch.float64)
        high = torch.as_tensor(module.action_box.high, dtype=torch.float64)
        ep, t, _ = _player_steps(demos, users)
        acts = demos.actions[ep, t].astype(np.float64)
        self.censored = not bool(np.any((acts < module.action_box.low)
                                        | (acts > module.action_box.high)))
        self.low, self.high = low, high

        def make(e: np.ndarray, s: np.ndarray, o: np.ndarray) -> tuple:
            obs = torch.as_tensor(demos.obs[e, s], dtype=torch.float32)
            return obs, torch.as_tensor(demos.actions[e, s], dtype=torch.float64), o

        self._setup(demos, users, chunk, make)

    def _standard(self, part: tuple, w: np.ndarray, rows: np.ndarray | None) -> tuple:
        obs, act, o = part
        if rows is not None:
            index = torch.as_tensor(rows)
            obs, act, o = obs[index], act[index], o[rows]
        loc, scale = self.module.distribution(obs, torch.as_tensor(w[o], dtype=torch.float32))
        loc, scale = loc.double(), scale.double()
        return (act - loc) / scale, (self.low - loc) / scale, (self.high - loc) / scale, \
            -scale.log() - _HALF_LOG_2PI, o

    @staticmethod
    def _censored(z: torch.Tensor, a: torch.Tensor, b: torch.Tensor, c: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Each component's log q of a clipped recording (an action on an edge: the mass
        beyond it), and the log masses below the low edge and above the high one."""
        log_lo, log_hi = torch.special.log_ndtr(a), torch.special.log_ndtr(-b)
        dens = torch.where(z <= a, log_lo, torch.where(z >= b, log_hi, c - 0.5 * z * z))
        return dens, log_lo, log_hi

    def _log_q(self, part: tuple, w: np.ndarray, rates: np.ndarray, rows: np.ndarray | None
               ) -> tuple[torch.Tensor, np.ndarray]:
        z, a, b, c, o = self._standard(part, w, rows)
        dens = self._censored(z, a, b, c)[0] if self.censored else c - 0.5 * z * z
        return dens.sum(-1), o

    def _terms(self, part: tuple, w: np.ndarray, rate: float, sel: np.ndarray
               ) -> tuple[torch.Tensor, torch.Tensor]:
        z, a, b, c, _ = self._standard(part, w, sel)
        if not self.censored:  # log q = c - z^2 / 2, z ~ N(0, 1): mean c - 1/2, variance 1/2
            return (-0.5 * (z * z - 1.0)).sum(-1), torch.full((len(z),), 0.5 * z.shape[1],
                                                               dtype=torch.float64)
        dens, log_lo, log_hi = self._censored(z, a, b, c)
        p_lo, p_hi = log_lo.exp(), log_hi.exp()
        pdf_a, pdf_b = (-0.5 * a * a - _HALF_LOG_2PI).exp(), (-0.5 * b * b - _HALF_LOG_2PI).exp()
        m0 = (1.0 - p_lo - p_hi).clamp_min(0.0)  # the interior's mass, and z^2's and z^4's
        m2 = m0 - (b * pdf_b - a * pdf_a)
        m4 = 3.0 * m2 - (b ** 3 * pdf_b - a ** 3 * pdf_a)
        mean = p_lo * log_lo + p_hi * log_hi + c * m0 - 0.5 * m2
        second = p_lo * log_lo ** 2 + p_hi * log_hi ** 2 + c * c * m0 - c * m2 + 0.25 * m4
        return (dens - mean).sum(-1), (second - mean * mean).clamp_min(0.0).sum(-1)


def action_steps(module: Any, demos: Trajectories, users: np.ndarray, chunk: int) -> _Steps:
    """The scored steps of ``users`` for this kind of policy network."""
    if isinstance(module, GaussianActorCritic):
        return GaussianSteps(module, demos, users, chunk)
    return CategoricalSteps(module, demos, users, chunk)
