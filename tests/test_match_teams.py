"""Fixed teams read jointly (irl/match_teams.py), on a world whose response to own w and to
the teammates' mean w is known: every player's returns move with both."""

from __future__ import annotations

import numpy as np
import pytest

from irl.amortised import AmortisedConfig, AmortisedEstimator
from irl.ensemble import returns_spread
from irl.experiments.matches import main
from irl.match_model import SLICES, MatchConfig, mixed_model
from irl.match_teams import closed_teams, error_groups, infer_teams, slice_share
from irl.metrics import interval_scores
from irl.response.model import ResponseModel
from irl.shipped import PAPER_PAIR_POLICY
from irl.trajectories import Trajectories

NAMES = ("damage", "heal")
RETURNS = AmortisedConfig(features="returns")


def _mean(w0: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The world: own w_0 and the teammates' mean w_0 ``t`` move the returns along one line,
    so a player's returns alone cannot tell the two apart; the team's can."""
    s = 3.0 * w0 + 2.0 * t
    return np.stack([s, 1.0 - s], axis=-1)


def _slices(episodes: int = 256, seed: int = 0) -> list[ResponseModel]:
    rng = np.random.default_rng(seed)
    w0 = np.linspace(0.0, 1.0, 21)
    design = np.column_stack([w0, 1.0 - w0])
    noise = rng.standard_normal((len(w0), episodes, 2))  # the same noise in every slice
    return [ResponseModel(design, _mean(w0, np.full_like(w0, t))[:, None, :] + noise, NAMES,
                          "0" * 64, {}, smoother="linear") for t in SLICES]  # fmt: skip


def _log(teams: np.ndarray, w0: np.ndarray, rounds: int, seed: int) -> Trajectories:
    """Every round each team plays one match against another; every player's episode."""
    rng = np.random.default_rng(seed)
    lineup, users, units, matches, ret = [], [], [], [], []
    for r in range(rounds):
        order = rng.permutation(len(teams)).reshape(-1, 2)
        for m, (x, y) in enumerate(order):
            row = [f"player:{u}" for u in (*teams[x], *teams[y])]
            for unit, u in enumerate((*teams[x], *teams[y])):
                mates = [v for v in (teams[x] if unit < 3 else teams[y]) if v != u]
                t = w0[mates].mean()
                ret.append(_mean(w0[u], t) + rng.standard_normal(2))
                lineup.append(row)
                users.append(u)
                units.append(unit)
                matches.append(r * len(order) + m)
    e = len(users)
    return Trajectories(
        obs=np.zeros((e, 1, 1), np.float32), actions=np.zeros((e, 1, 1), np.int64),
        subrewards=np.asarray(ret, np.float32)[:, None, :], lengths=np.ones(e, np.int64),
        weights=np.column_stack([w0[users], 1.0 - w0[users]]), users=np.asarray(users),
        subreward_names=NAMES, observation_names=("x",), matches=np.asarray(matches),
        units=np.asarray(units), lineup=np.asarray(lineup), lineup_weights=np.stack(
            [np.column_stack([w0[ids], 1.0 - w0[ids]]) for ids in np.char.replace(
                np.asarray(lineup), "player:", "").astype(int)]))  # fmt: skip


def test_closed_teams_finds_parties_and_only_parties() -> None:
    teams = np.arange(12).reshape(4, 3)[:, ::-1]
    log = _log(teams, np.linspace(0, 1, 12), rounds=4, seed=1)
    np.testing.assert_array_equal(closed_teams(log), np.sort(teams, axis=1)[np.argsort(
        teams.min(axis=1))])  # fmt: skip
    # One player moved to another team in one round: no longer fixed teams.
    moved = log.lineup.copy()
    first = np.flatnonzero(log.matches == 0)
    moved[first] = moved[first][:, [3, 1, 2, 0, 4, 5]]
    swapped = Trajectories(**{**{f: getattr(log, f) for f in log.__dataclass_fields__},
                              "lineup": moved})  # fmt: skip
    assert closed_teams(swapped) is None


def test_joint_teams_read_the_teammates_out_of_a_players_returns() -> None:
    rng = np.random.default_rng(5)
    w0 = rng.random(30)
    teams = rng.permutation(30).reshape(10, 3)
    log = _log(teams, w0, rounds=32, seed=6)
    slices = _slices()
    post = infer_teams(log, closed_teams(log), lambda s: mixed_model(slices, s), SLICES,
                       RETURNS)  # fmt: skip
    np.testing.assert_array_equal(post.players, np.arange(30))
    joint = interval_scores(w0, post.mean[:, 0], post.lower[:, 0], post.upper[:, 0])
    # Read against teammates at the population's middle, a player's own w absorbs theirs.
    middle = AmortisedEstimator(mixed_model(slices, slice_share(0.5, SLICES)), RETURNS)
    naive = middle.infer_demos(log)
    blind = interval_scores(w0, naive.mean[:, 0], naive.lower[:, 0], naive.upper[:, 0])
    assert joint["mae"] < 0.5 * blind["mae"]
    assert joint["coverage"] >= 0.8 and joint["rho"] > 0.97
    assert np.all((post.lower <= post.mean) & (post.mean <= post.upper))
    np.testing.assert_allclose(post.mean.sum(axis=1), 1.0)
    # A team's posterior does not depend on which other teams share the log.
    keep = np.isin(log.users, teams[:5].ravel())
    part = Trajectories(**{f: (v[keep] if isinstance(v, np.ndarray) and len(v) == len(keep)
                               else v) for f in log.__dataclass_fields__
                           for v in [getattr(log, f)]})  # fmt: skip
    alone = infer_teams(part, closed_teams(part), lambda s: mixed_model(slices, s), SLICES,
                        RETURNS)  # fmt: skip
    rows = np.searchsorted(post.players, alone.players)
    np.testing.assert_allclose(alone.mean, post.mean[rows], atol=1e-12)


def test_joint_teams_refuse_what_they_cannot_read() -> None:
    slices = _slices(episodes=32)
    log = _log(np.arange(6).reshape(2, 3), np.linspace(0, 1, 6), rounds=4, seed=2)
    with pytest.raises(ValueError, match="features='returns'"):
        infer_teams(log, closed_teams(log), lambda s: mixed_model(slices, s), SLICES,
                    AmortisedConfig(features="quantiles"))  # fmt: skip
    with pytest.raises(ValueError, match="at least 2"):
        infer_teams(log, closed_teams(log), lambda s: mixed_model(slices, s), SLICES,
                    RETURNS, points=1)  # fmt: skip
    np.testing.assert_allclose(slice_share(0.3, SLICES), [0.0, 0.8, 0.2, 0.0, 0.0])
    np.testing.assert_allclose(slice_share(1.0, SLICES), [0.0, 0.0, 0.0, 0.0, 1.0])


def test_matches_experiment_refuses_players_it_cannot_use(tmp_path, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--out", str(tmp_path / "a"), "--players", str(tmp_path / "missing.pt")])
    assert exc.value.code == 2 and "no such file" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="arena differs"):
        main(["--out", str(tmp_path / "b"), "--players", str(PAPER_PAIR_POLICY)])


def test_a_policy_spread_widens_every_interval_of_the_match_model() -> None:
    spread = returns_spread()
    assert spread.shape == (2, 2) and np.linalg.eigvalsh(spread).min() > 0
    config = MatchConfig(policy_spread=tuple(map(tuple, spread)))
    np.testing.assert_array_equal(config.extra_error(), spread)
    assert MatchConfig(policy_spread=spread) == config  # an array is stored as its values
    with pytest.raises(ValueError, match=r"\(K, K\)"):
        MatchConfig(policy_spread=np.ones(3))
    with pytest.raises(ValueError, match="features='returns'"):
        MatchConfig(policy_spread=((1.0, 0.0), (0.0, 1.0)), amortised=AmortisedConfig())
    slices = _slices(episodes=64)
    log = _log(np.arange(12).reshape(4, 3), np.linspace(0.05, 0.95, 12), rounds=16, seed=3)
    args = (log, closed_teams(log), lambda s: mixed_model(slices, s), SLICES, RETURNS)
    plain, wide = infer_teams(*args), infer_teams(*args, extra_error=0.05 * np.eye(2))
    assert np.all(wide.upper - wide.lower >= plain.upper - plain.lower - 1e-12)
    assert np.mean(wide.upper - wide.lower) > 1.2 * np.mean(plain.upper - plain.lower)


def test_the_spread_widens_only_the_listed_players() -> None:
    spread = returns_spread()
    config = MatchConfig(policy_spread=spread, spread_players=(1, 4))
    players = np.arange(6)
    extra = config.extra_error(players)
    assert extra.shape == (6, 2, 2) and config.spread_players == (1, 4)
    np.testing.assert_array_equal(extra[[1, 4]], np.stack([spread, spread]))
    assert not extra[[0, 2, 3, 5]].any()
    np.testing.assert_array_equal(MatchConfig(policy_spread=spread).extra_error(players), spread)
    groups = error_groups(extra, 6)
    assert sorted(tuple(rows) for rows, _ in groups) == [(0, 2, 3, 5), (1, 4)]
    with pytest.raises(ValueError, match="one per player"):
        error_groups(extra[:3], 6)
    slices = _slices(episodes=64)
    log = _log(np.arange(12).reshape(4, 3), np.linspace(0.05, 0.95, 12), rounds=16, seed=3)
    args = (log, closed_teams(log), lambda s: mixed_model(slices, s), SLICES, RETURNS)
    listed = np.isin(log.user_ids(), [1, 4])
    one = infer_teams(*args, extra_error=listed[:, None, None] * (0.05 * np.eye(2))[None])
    plain = infer_teams(*args)
    # The listed players are widened; teams without one are read as before.
    width, plain_width = one.upper - one.lower, plain.upper - plain.lower
    assert np.all(width[listed] > plain_width[listed])
    untouched = log.user_ids() >= 6  # teams (6, 7, 8) and (9, 10, 11)
    np.testing.assert_array_equal(one.mean[untouched], plain.mean[untouched])
    np.testing.assert_array_equal(one.lower[untouched], plain.lower[untouched])
