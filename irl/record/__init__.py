"""Recording demonstrations: the one way episodes become a demonstrations file.

Wrap the env you step, name who plays which unit, play, close: the file (schema 2,
:mod:`irl.demos`) says for every episode its match, its unit and who played every unit of
that match, and loads and infers as it is.

==============================  =============================================================
the env                         the recorder
==============================  =============================================================
``arena.parallel_env()``        ``RecordDemosParallel(env, out, ...)``: the same env, recording
``arena.env()`` (AEC)           ``record_aec(env, out, ...)``: use the AEC env it returns
``arena.SingleAgentArena``      ``RecordDemos(env, out, ...)``: a Gymnasium wrapper
``mo_gymnasium.make(id)``       ``RecordDemos(env, out, ...)``, features as the batched
                                adapter (``arena.mo_gymnasium_env``) computes them
any ``BatchedEnv``              ``BatchRecorder(env, out, ...)``: call ``after_step(step)``
                                after each step of an ``arena.rollout.Rollout``
simulated players               ``record_policy(factory, out, policy, weights, episodes)``,
                                or ``python -m irl.record --policy P --weights 0.8,0.2 ...``
==============================  =============================================================

Every recorder takes (:class:`irl.record.recorder.Recorder`): ``units`` to record (default
every unit), ``players`` (``{unit: id}`` or ``(match, unit) -> id``), ``user_names``
(``{id: "alice"}``), ``others`` (who played the units not recorded: a bot or policy object,
a token such as ``"bot:heuristic"``, ``{unit: either}``; default ``"unknown"``) and
``true_weights`` (``None`` for real players, ``"env"`` for simulated ones, or the vectors).

Streaming: every finished match is written at once as a durable part in ``<out>.parts/``;
``close()`` merges the parts into ``out`` and removes them. After a crash, read the parts
with ``irl.load_demos("<out>.parts")`` or merge them with :func:`recover` (``python -m
irl.record recover OUT``); at most the match in progress is lost.

Two players in the PettingZoo loop, recorded and inferred with the shipped policy (the
players here are that policy at two w; a studio's players are its users)::

    import torch
    import arena, irl
    from irl.record import RecordDemosParallel
    from selfplay.bots import HeuristicBot
    from selfplay.checkpoint import ContextualPolicy

    torch.manual_seed(0)
    policy, bot = ContextualPolicy.load(irl.DEFAULT_POLICY), HeuristicBot()
    w = {0: [0.8, 0.2], 1: [0.2, 0.8]}               # alice deals damage, bob heals
    env = RecordDemosParallel(arena.parallel_env(), "players.npz", units=["home_0"],
                              players=lambda match, unit: match % 2, others=bot,
                              user_names={0: "alice", 1: "bob"}, true_weights="env")
    for match in range(20):
        obs, infos = env.reset(seed=match, options={"weights": {"home_0": w[match % 2]}})
        while env.agents:
            actions = env.act(bot, obs, infos)
            if "home_0" in env.agents:
                actions |= env.act(policy, {"home_0": obs["home_0"]}, infos)
            obs, rewards, terminations, truncations, infos = env.step(actions)
    env.close()
    posterior = irl.infer_weights("players.npz")      # every player's w, with intervals
    print(posterior.columns())

Two players of an MO-Gymnasium env, with a scripted policy and a response model simulated
for it on the spot (a trained contextual policy goes where ``diver`` is)::

    import mo_gymnasium as mo_gym
    import numpy as np
    import torch
    import irl
    from arena.mo_gymnasium_env import MOGymnasiumBatch
    from irl.record import RecordDemos

    class Diver(torch.nn.Module):  # right towards column 9 w_0, then down; 20% random
        rng = np.random.default_rng(0)
        def forward(self, obs, w, mask=None):
            a = np.where(self.rng.random(len(obs)) < 9 * w[:, 0] - obs[:, 1], 3, 1)  # 3: right
            return np.where(self.rng.random(len(a)) < 0.2, self.rng.integers(0, 4, len(a)),
                            a)[:, None]                                        # 1: down

    diver, w = Diver(), {0: [0.9, 0.1], 1: [0.2, 0.8]}   # alice: treasure, bob: time
    env = RecordDemos(mo_gym.make("deep-sea-treasure-v0"), "dst.npz", scale_observations=False,
                      players=lambda match, unit: match % 2, user_names={0: "alice", 1: "bob"},
                      true_weights=lambda match, unit: w[match % 2])
    for match in range(80):
        obs, info = env.reset(seed=match)
        done = False
        while not done:
            action = diver(obs[None].astype(np.float32), np.array([w[match % 2]]))[0, 0]
            obs, reward, terminated, truncated, info = env.step(action)
            done = terminated or truncated
    env.close()
    world = lambda n: MOGymnasiumBatch("deep-sea-treasure-v0", n, scale_observations=False)
    model = irl.build_response(diver, world, irl.DesignConfig(episodes=48, grid=9))
    posterior = irl.AmortisedEstimator(model).infer_demos(irl.load_demos("dst.npz"))
    print(posterior.columns())
"""

from irl.record.batched import BatchRecorder, record_policy
from irl.record.recorder import Game, Recorder
from irl.record.stream import recover
from irl.record.wrappers import RecordDemos, RecordDemosParallel, record_aec

__all__ = ["BatchRecorder", "Game", "RecordDemos", "RecordDemosParallel", "Recorder",
           "record_aec", "record_policy", "recover"]
