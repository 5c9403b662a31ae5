"""selfplay.morl_baselines: a morl-baselines Envelope agent as a contextual policy of ours."""

import numpy as np
import pytest
import torch

pytest.importorskip("morl_baselines")
mo_gymnasium = pytest.importorskip("mo_gymnasium")

from arena.mo_gymnasium_env import MOGymnasiumBatch  # noqa: E402
from selfplay.morl_baselines import EnvelopePolicy  # noqa: E402

ENV = "deep-sea-treasure-v0"


def agent(seed: int = 0):
    from morl_baselines.multi_policy.envelope.envelope import Envelope

    torch.manual_seed(seed)  # Envelope draws its initial weights from torch's global generator
    return Envelope(mo_gymnasium.make(ENV), net_arch=[32, 32], log=False, seed=0)


def test_the_policy_acts_as_envelope_does_and_respects_masks():
    a = agent()
    pol = EnvelopePolicy.from_agent(a)
    rng = np.random.default_rng(0)
    obs = rng.integers(0, 11, (6, 2)).astype(np.float32)
    w = rng.dirichlet([1.0, 1.0], 6)
    got = pol(obs, w)
    assert got.shape == (6, 1) and got.dtype == np.int64
    assert got[:, 0].tolist() == [a.eval(o, x) for o, x in zip(obs, w, strict=True)]
    mask = np.zeros((6, 4), bool)
    mask[:, 2] = True
    assert (pol(obs, w, mask) == 2).all()


def test_save_load_round_trip_is_weights_only(tmp_path):
    a = agent()
    a.save(save_replay_buffer=False, save_dir=str(tmp_path), filename="env")
    back = EnvelopePolicy.load(tmp_path / "env.tar", 2, 4, 2, net_arch=(32, 32))
    for x, y in zip(back.state_dict().values(), EnvelopePolicy.from_agent(a).state_dict()
                    .values(), strict=True):  # fmt: skip
        assert torch.equal(x, y)
    with pytest.raises(ValueError, match="does not fit"):
        EnvelopePolicy.load(tmp_path / "env.tar", 2, 4, 2, net_arch=(64, 64))
    a.save(save_replay_buffer=True, save_dir=str(tmp_path), filename="buffer")
    with pytest.raises(ValueError, match="not a weights-only Envelope file"):
        EnvelopePolicy.load(tmp_path / "buffer.tar", 2, 4, 2, net_arch=(32, 32))


def test_our_irl_runs_on_it_unchanged_and_a_policy_blind_to_w_is_refused_by_name():
    from irl.amortised import AmortisedEstimator
    from irl.population import record_population
    from irl.response import DesignConfig, build_response

    factory = lambda n: MOGymnasiumBatch(ENV, n, max_episode_steps=20,  # noqa: E731
                                         scale_observations=False)
    design = DesignConfig(grid=5, episodes=4, workers=1)
    blind = build_response(EnvelopePolicy.from_agent(agent(0)), factory, design, progress=False)
    assert np.ptp(blind.returns, axis=(0, 1)).max() == 0  # this untrained net ignores w
    with pytest.raises(ValueError, match="returns never vary"):
        AmortisedEstimator(blind)
    pol = EnvelopePolicy.from_agent(agent(2))  # one whose greedy play changes with w
    model = build_response(pol, factory, design, progress=False)
    assert model.returns.shape == (5, 4, 2)
    w = np.array([[0.2, 0.8], [0.7, 0.3]])
    pop = record_population(pol, factory, w, episodes=3, seed=0, lean=True)
    post = AmortisedEstimator(model)(pop.returns, model.subreward_names)
    assert post.mean.shape == (2, 2) and np.all(post.lower <= post.upper)
