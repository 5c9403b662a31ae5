"""Does a player act like the policy? A test on the player's own actions.

A player's returns cannot tell a player of the policy from a player of another policy
trained the same way: another policy at w looks like this one at some other w, and the
population's likelihood of its returns is as high (``benchmarks/policy_evidence.py``). The
actions can. Under the policy at the player's w every step's

    d_t = log q(a_t | s_t) + H(q(. | s_t)),     q = pi(. | s_t, w) at the player's level,

has mean 0 given the state, whatever the states were, so their sum is a martingale and

    z = sum_t d_t / sqrt(sum_t Var_q[log q(a | s_t)])

is standard normal for a player who is the policy (the martingale central limit theorem;
no simulation). The test is made at the w near the player's estimate under which their
actions are most likely (:func:`nearby`), so an estimate off by as much as 0.2 does not flag
the policy's own players. A player who is not the policy takes actions the policy finds
less likely than its own: z is large and negative (on the paper's population, 16 episodes a
player, the policy's own players give z of -0.3 +- 0.9, players of two independently
trained policies -40 +- 5 and -41 +- 8: ``benchmarks/action_test.py``). A one-sided
p-value below ``alpha`` flags the player.

Only the action components that are never masked for an acting unit are scored (in the
arena: move, rotate, chase focus), because demonstrations do not record the masks and a
masked choice changes q. The level is the player's rationality: ``sampled`` (the policy
itself), ``randomE`` (a uniformly random action at rate E, which replaces every component
at once) or ``greedy`` (the policy's most likely choice: fits when every scored step is
it); a player fits when any of the estimator's levels fits. Continuous actions are clipped
to their box when played, so their log-density is not the policy's: they are not tested.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch

from arena.actions import CHASE, MOVE, ROTATE
from irl.amortised import AmortisedEstimator, Posterior
from irl.response.design import simplex_lattice
from irl.trajectories import Trajectories
from selfplay.checkpoint import ContextualPolicy
from selfplay.policy import ContextualActorCritic

__all__ = ["ALPHA", "OTHER_WORLD", "PROFILE_STEPS", "UNKNOWN_WORLD", "PolicyFit",
           "categorical_module", "level_rate", "nearby", "overridden", "policy_fit",
           "scored_components", "step_terms", "testable", "unlike_note", "widen_unlike",
           "with_action_test"]

ALPHA = 1e-3
"""The test's level: a player the policy itself would act as with probability below it is
flagged (about 1 in 1,000 of the policy's own players)."""

_ARENA_FREE = (MOVE, ROTATE, CHASE)  # never masked for a living unit (arena.actions)
_MAX_JOINT = 4096  # joint outcomes of the scored components a random-action level enumerates


@dataclass(frozen=True)
class PolicyFit:
    """Every player's action test against the policy (one row per player)."""

    players: np.ndarray
    """(P,) user ids."""
    z: np.ndarray
    """(P,) the test statistic at the best-fitting level that has one (greedy has none)."""
    p_value: np.ndarray
    """(P,) one-sided: how likely actions this unlike the policy's are for the policy
    itself, at the best-fitting level (greedy: 1 when every step is the most likely
    choice, else 0)."""
    greedy_share: np.ndarray
    """(P,) the share of scored steps at the policy's most likely choice (the best over the
    w looked at)."""
    steps: np.ndarray
    """(P,) steps scored."""
    weights: np.ndarray
    """(P, K) the w each player was tested at."""
    alpha: float = ALPHA

    @property
    def unlike(self) -> np.ndarray:
        """(P,) bool: the player does not act like the policy at any level."""
        return self.p_value < self.alpha

    def with_rows(self, rows: np.ndarray, other: PolicyFit) -> PolicyFit:
        """This test with the players at ``rows`` replaced by ``other``'s, in that order."""
        out = {}
        for name in ("z", "p_value", "greedy_share", "steps", "weights"):
            values = getattr(self, name).copy()
            values[rows] = getattr(other, name)
            out[name] = values
        return replace(self, **out)


def testable(policy: Any, demos: Trajectories) -> bool:
    """Whether :func:`policy_fit` can test these players: a categorical contextual policy
    and discrete actions."""
    module = policy.module if isinstance(policy, ContextualPolicy) else policy
    return isinstance(module, ContextualActorCritic) and demos.actions.dtype.kind != "f"


def with_action_test(policy: Any, demos: Trajectories, post: Posterior) -> Posterior:
    """``post`` with every player's action test (``action_fit_p``) near their posterior mean
    (:func:`nearby`) at the posterior's levels; unchanged where they cannot be tested."""
    if not testable(policy, demos) or post.players is None:
        return post
    fit = policy_fit(policy, demos, post.players, post.mean, post.levels,
                     alpha=post.misfit_alpha)
    return replace(post, action_fit_p=fit.p_value)


def unlike_note(post: Posterior, widened: bool | str) -> str | None:
    """One line for the user when some players do not act like the policy; ``widened``
    says whether their intervals were widened, or (a string) why not."""
    flags = post.unlike_policy
    if flags is None or not flags.any():
        return None
    how = ("their intervals are widened by the ensemble's spread" if widened is True else
           f"their intervals were not widened: {widened}" if widened else
           "no ensemble widened their intervals (--ensemble, irl.ensemble)")
    return (f"{int(flags.sum())} of {len(post)} players do not act like the policy at any w "
            f"near their estimate (the action test, p < {post.misfit_alpha:g}): their w is "
            f"read in this policy's terms, which another policy's need not share; {how}")


UNKNOWN_WORLD = ("the co-players are unknown (the co-player library), and the ensemble's "
                 "spread is measured against the response models' own")
"""Why a flagged player is not widened when the co-players' kind was inferred."""

OTHER_WORLD = ("the ensemble's spread is measured against the response models' co-players, "
               "and the demonstrations' differ (for a match log: --match-model)")
"""Why a flagged player is not widened when the co-player check was overridden."""


def overridden(notes: Sequence[str]) -> bool:
    """Whether the co-player check was overridden (``--ignore-coplayers`` on demonstrations
    whose co-players differ from the models'): the ensemble's spread then describes another
    world, and is not applied."""
    return any(n.startswith("overridden:") for n in notes)


def level_rate(name: str) -> float | None:
    """The rate of random actions of a rationality level's name (``"sampled"`` 0,
    ``"random0.25"`` 0.25, suffixes ``@kind`` and ``#policy`` ignored); None for greedy."""
    base = name.split("@")[0].split("#")[0]
    if base == "greedy":
        return None
    if base == "sampled":
        return 0.0
    if base.startswith("random"):
        return float(base[len("random"):])
    raise ValueError(f"unknown rationality level {name!r}: expected sampled, greedy or "
                     "random<rate>")


def scored_components(env_config: dict | None, num_components: int) -> tuple[int, ...]:
    """The action components the test scores: those never masked for an acting unit."""
    if (env_config or {}).get("env", "VectorArena") == "VectorArena":
        return _ARENA_FREE
    return tuple(range(num_components))


def categorical_module(policy: ContextualPolicy | ContextualActorCritic
                       ) -> ContextualActorCritic:
    """The categorical contextual network of a policy, or a clear error."""
    module = policy.module if isinstance(policy, ContextualPolicy) else policy
    if not isinstance(module, ContextualActorCritic):
        raise TypeError("the action test needs a categorical contextual policy "
                        f"(ContextualActorCritic), got {type(module).__name__}")
    return module


def _joint_log_q(lps: list[torch.Tensor], rate: float) -> torch.Tensor:
    """(N, J) log q of every joint outcome of the scored components: the policy's choice
    with probability 1 - rate, a uniform one with probability rate."""
    joint = lps[0]
    for lp in lps[1:]:
        joint = (joint[:, :, None] + lp[:, None, :]).reshape(len(joint), -1)
    if rate == 0.0:
        return joint
    uniform = -math.log(joint.shape[1])
    return torch.logaddexp(joint + math.log1p(-rate), torch.full_like(joint, uniform +
                                                                       math.log(rate)))


def step_terms(lps: list[torch.Tensor], chosen: torch.Tensor, rate: float
               ) -> tuple[torch.Tensor, torch.Tensor]:
    """(N,) each step's d_t and Var_q[log q] at one random-action rate."""
    if rate == 0.0:  # the components are independent: sums over components
        d = torch.zeros(len(chosen), dtype=torch.float64)
        var = torch.zeros_like(d)
        for i, lp in enumerate(lps):
            lp = lp.double()
            p = lp.exp()
            ent = -(p * lp).sum(-1)
            d += lp.gather(-1, chosen[:, i:i + 1]).squeeze(-1) + ent
            var += (p * lp * lp).sum(-1) - ent * ent
        return d, var
    lq = _joint_log_q([lp.double() for lp in lps], rate)
    index = torch.zeros(len(chosen), dtype=torch.long)
    for i, lp in enumerate(lps):
        index = index * lp.shape[1] + chosen[:, i]
    q = lq.exp()
    ent = -(q * lq).sum(-1)
    return lq.gather(-1, index[:, None]).squeeze(-1) + ent, (q * lq * lq).sum(-1) - ent * ent


PROFILE_STEPS = (0.05, 0.1, 0.2)
"""How far from the given w the test looks for the w that explains the actions best."""


def nearby(weights: np.ndarray, steps: Sequence[float] = PROFILE_STEPS) -> np.ndarray:
    """(C, P, K) each player's w and the points ``step`` of weight away from it towards every
    other sub-reward (mass moved from one weight to another, clipped to the simplex)."""
    w = np.asarray(weights, np.float64)
    k = w.shape[1]
    out = [w]
    for j in range(k):
        for i in range(k):
            if i == j:
                continue
            for step in steps:
                moved = np.minimum(w[:, j], step)  # what weight j can give
                c = w.copy()
                c[:, j] -= moved
                c[:, i] += moved
                out.append(c)
    return np.stack(out)


def _scan(module: ContextualActorCritic, parts: list, comps: list[int], cands: np.ndarray,
          players: int) -> tuple[np.ndarray, np.ndarray]:
    """(C, P) each candidate w's log likelihood of every player's scored actions (the
    sampled level), and the number of their steps at the policy's most likely choice."""
    ll = np.zeros((len(cands), players))
    at_mode = np.zeros_like(ll)
    for obs, chosen, o in parts:
        for c, cand in enumerate(cands):
            lps = module.log_probs(obs, torch.as_tensor(cand[o], dtype=torch.float32))
            lps = [lps[i] for i in comps]
            step = sum(lp.gather(-1, chosen[:, i:i + 1]).squeeze(-1) for i, lp in enumerate(lps))
            np.add.at(ll[c], o, step.double().numpy())
            mode = torch.stack([lp.argmax(-1) for lp in lps], -1)
            np.add.at(at_mode[c], o, (mode == chosen).all(-1).numpy().astype(np.float64))
    return ll, at_mode


def policy_fit(policy: ContextualPolicy | ContextualActorCritic, demos: Trajectories,
               users: Sequence[int], weights: np.ndarray | None = None,
               levels: Sequence[str] = ("sampled",), alpha: float = ALPHA,
               profile: bool = True, chunk: int = 32768) -> PolicyFit:
    """Test every one of ``users`` (their episodes in ``demos``) against the policy at their
    ``weights`` (P, K), e.g. the posterior means, at each of ``levels`` (the estimator's
    rationality levels); a player fits at the level that fits best. With ``profile`` a
    player the test flags is tested again at the w of :func:`nearby` under which their
    actions are most likely (an estimate of w off by 0.1 would otherwise flag one in eight
    of the policy's own players at 64 episodes each); the others cost one pass. Without
    ``weights`` each player starts from the point of a lattice of step 0.1 over the simplex
    under which their actions are most likely."""
    users = np.asarray(users, np.int64)
    first = _fit(policy, demos, users, weights, levels, alpha, False, chunk)
    flagged = np.flatnonzero(first.unlike)
    if not profile or not len(flagged):
        return first
    again = _fit(policy, demos, users[flagged], first.weights[flagged], levels, alpha, True,
                 chunk)
    return first.with_rows(flagged, again)


def _fit(policy: ContextualPolicy | ContextualActorCritic, demos: Trajectories,
         users: np.ndarray, weights: np.ndarray | None, levels: Sequence[str], alpha: float,
         search: bool, chunk: int) -> PolicyFit:
    """:func:`policy_fit` at the given w (``search``: at the likeliest of :func:`nearby`)."""
    module = categorical_module(policy)
    users = np.asarray(users, np.int64)
    k = module.num_subrewards
    if weights is not None and np.shape(weights) != (len(users), k):
        raise ValueError(f"weights: expected ({len(users)}, {k}), one row per user, got "
                         f"{np.shape(weights)}")
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha}")
    if demos.actions.dtype.kind == "f":
        raise ValueError("the action test needs discrete actions (continuous ones are clipped "
                         "to their box when played, so their density is not the policy's)")
    comps = list(scored_components(demos.metadata.get("env_config"), len(module.action_nvec)))
    rates = sorted({r for r in map(level_rate, levels) if r is not None})
    greedy = any(level_rate(name) is None for name in levels)
    if any(r > 0 for r in rates) and np.prod([module.action_nvec[c] for c in comps]) > _MAX_JOINT:
        raise ValueError("a random-action level of this many joint choices is not tested")
    row = {int(u): j for j, u in enumerate(users)}
    ep, t = np.nonzero(demos.valid() & np.isin(demos.users, users)[:, None])
    owner = np.array([row[int(u)] for u in demos.users[ep]], np.int64) if len(ep) else ep
    parts = [(torch.as_tensor(demos.obs[ep[i:i + chunk], t[i:i + chunk]], dtype=torch.float32),
              torch.as_tensor(demos.actions[ep[i:i + chunk], t[i:i + chunk]][:, comps],
                              dtype=torch.long), owner[i:i + chunk])
             for i in range(0, len(ep), chunk)]  # fmt: skip
    everyone = np.arange(len(users))
    with torch.no_grad():
        if weights is None:
            lattice = simplex_lattice(k, 10)
            ll, _ = _scan(module, parts, comps,
                          np.repeat(lattice[:, None], len(users), axis=1), len(users))
            weights = lattice[ll.argmax(axis=0)]
        w = np.asarray(weights, np.float64)
        # The test at the likeliest candidate; greedy judged at the best share of them.
        cands = nearby(w) if search else w[None]
        ll, at_mode = _scan(module, parts, comps, cands, len(users))
        w = cands[ll.argmax(axis=0), everyone]
        d = np.zeros((len(users), len(rates)))
        var = np.zeros_like(d)
        for obs, chosen, o in parts:
            lps = module.log_probs(obs, torch.as_tensor(w[o], dtype=torch.float32))
            lps = [lps[c] for c in comps]
            for j, rate in enumerate(rates):
                dj, vj = step_terms(lps, chosen, rate)
                np.add.at(d[:, j], o, dj.numpy())
                np.add.at(var[:, j], o, vj.numpy())
    steps = np.bincount(owner, minlength=len(users)).astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(var > 0, d / np.sqrt(var), 0.0)
    p = 0.5 * np.vectorize(math.erfc, otypes=[float])(-z / math.sqrt(2.0)) if rates else \
        np.zeros((len(users), 0))  # fmt: skip
    best = p.argmax(axis=1) if rates else np.zeros(len(users), np.int64)
    z_best = z[everyone, best] if rates else np.full(len(users), np.nan)
    p_best = p[everyone, best] if rates else np.zeros(len(users))
    share = np.where(steps > 0, at_mode.max(axis=0) / np.maximum(steps, 1), np.nan)
    if greedy:
        p_best = np.where(share == 1.0, 1.0, p_best)
    p_best = np.where(steps > 0, p_best, 1.0)  # nothing scored: nothing against the player
    return PolicyFit(users, z_best, p_best, share, steps, w, float(alpha))


def widen_unlike(post: Posterior, wide: AmortisedEstimator, demos: Trajectories
                 ) -> Posterior:
    """``post`` (tested: ``action_fit_p``) with every player unlike the policy read again by
    ``wide``, the same response models with an ensemble's spread in the model error
    (``AmortisedEstimator(models, config, ensemble)``), under the same prior over the
    levels. A player of another policy is read in this policy's terms and its interval
    widened by how far such policies lie apart; the policy's own players keep theirs."""
    flags = post.unlike_policy
    if flags is None or not flags.any():
        return post
    if post.players is None:
        raise ValueError("widen_unlike needs the posterior's player ids")
    rows = np.flatnonzero(flags)
    ids, stats = wide.demo_stats(demos, post.players[rows])
    again = wide.infer(stats, post.level_prior)
    again = replace(again, players=ids, action_fit_p=post.action_fit_p[rows])
    return post.with_rows(rows, again)
