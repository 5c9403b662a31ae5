"""Stable-Baselines3 PPO on the single-agent view: does the README's snippet learn what w asks?

    python benchmarks/sb3_single_agent.py --total-steps 50000 --eval-every 10240

Trains SB3's ``PPO("MlpPolicy", env)`` on ``arena.SingleAgentArena(weights=w,
others=HeuristicBot())`` (the default game: sub-rewards damage_to_units, hp_healed) and prints,
before and after training, over the same seeded evaluation episodes: the mean return
``w . phi``, the mean episode length (the unit dies, or 150 steps) and the mean episode sum of
every sub-reward (``info["subrewards"]``), for the policy sampled as it trains and for its greedy
action. Deaths are the episodes that ended by termination. A snippet teaches the right thing
when the return rises through the sub-reward w weights (damage dealt for w = (1, 0)), not
through the episode's length.

Everything is seeded (PPO's ``seed``, the evaluation episodes' ``reset(seed=...)`` and torch's
generator before each evaluation); torch runs on one thread. ``--ppo KEY=VALUE`` passes PPO
arguments (Python literals: ``--ppo n_steps=512 ent_coef=0.01``).
"""

from __future__ import annotations

import argparse
import ast
import shlex
import sys
import time

import numpy as np
import torch


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--total-steps", type=int, default=50_000, help="PPO's learn(total_timesteps)")
    p.add_argument("--weights", type=float, nargs="+", default=[1.0, 0.0],
                   help="the controlled unit's w on (damage_to_units, hp_healed)")
    p.add_argument("--others", choices=("heuristic", "random"), default="heuristic",
                   help="who plays the other five units: selfplay.HeuristicBot() or uniform "
                        "random actions")
    p.add_argument("--seed", type=int, default=0, help="PPO's seed")
    p.add_argument("--eval-episodes", type=int, default=50, help="evaluation episodes")
    p.add_argument("--eval-seed", type=int, default=10_000,
                   help="episode i of the evaluation is reset(seed=eval_seed + i)")
    p.add_argument("--ppo", nargs="*", default=[], metavar="KEY=VALUE",
                   help="PPO keyword arguments, values as Python literals")
    p.add_argument("--eval-every", type=int, default=0,
                   help="also evaluate after every this many steps (0: before and after only); "
                        "training is the same either way")
    p.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    return p.parse_args(argv)


def ppo_kwargs(pairs: list[str]) -> dict:
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep:
            raise SystemExit(f"--ppo: expected KEY=VALUE, got {pair!r}")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key] = value  # a bare string, e.g. an activation's name
    return out


def make_env(args: argparse.Namespace):
    import arena
    from selfplay import HeuristicBot

    others = HeuristicBot() if args.others == "heuristic" else None
    return arena.SingleAgentArena(weights=args.weights, others=others)


def evaluate(model, env, episodes: int, seed: int, deterministic: bool) -> dict:
    """Mean return, length, deaths and per-sub-reward episode sums over seeded episodes."""
    rng_state = torch.get_rng_state()  # training goes on as if nothing was evaluated
    torch.manual_seed(seed)  # the sampled actions are drawn from torch's generator
    returns, lengths, deaths, phis = [], [], [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        ret, length, phi, done, term = 0.0, 0, np.zeros(env.k), False, False
        while not done:
            action, _ = model.predict(obs, deterministic=deterministic)
            obs, r, term, trunc, info = env.step(action)
            ret += r
            length += 1
            phi += info["subrewards"]
            done = term or trunc
        returns.append(ret)
        lengths.append(length)
        deaths.append(term)
        phis.append(phi)
    torch.set_rng_state(rng_state)
    return {"return": float(np.mean(returns)), "return_sd": float(np.std(returns)),
            "length": float(np.mean(lengths)), "deaths": float(np.mean(deaths)),
            "phi": np.mean(phis, axis=0)}


def report(label: str, stats: dict, names: tuple[str, ...]) -> None:
    phi = "  ".join(f"{n} {v:7.2f}" for n, v in zip(names, stats["phi"], strict=True))
    print(f"{label:<18} return {stats['return']:7.2f} (sd {stats['return_sd']:6.2f})  "
          f"length {stats['length']:6.1f}  died {stats['deaths']:4.0%}  {phi}", flush=True)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    from stable_baselines3 import PPO

    print("$ " + shlex.join([sys.executable, *sys.argv]), flush=True)
    env = make_env(args)
    names = tuple(env.config.subrewards)
    kwargs = ppo_kwargs(args.ppo)
    print(f"env: SingleAgentArena(weights={args.weights}, others={args.others}), sub-rewards "
          f"{names}; PPO('MlpPolicy', env, seed={args.seed}, **{kwargs}); "
          f"{args.eval_episodes} evaluation episodes, seeds {args.eval_seed}.."
          f"{args.eval_seed + args.eval_episodes - 1}", flush=True)
    model = PPO("MlpPolicy", env, seed=args.seed, **kwargs)
    evaluation = make_env(args)

    def evaluate_both(label: str) -> None:
        for deterministic, kind in ((False, "sampled"), (True, "greedy")):
            stats = evaluate(model, evaluation, args.eval_episodes, args.eval_seed,
                             deterministic)
            report(f"{label}, {kind}", stats, names)

    evaluate_both("before")
    seconds = 0.0
    # learn() in chunks with reset_num_timesteps=False collects the same rollouts as one call
    # (the env is not reset between chunks; PPO's default schedules are constant).
    chunk = args.eval_every or args.total_steps
    while model.num_timesteps < args.total_steps:
        start = time.perf_counter()
        model.learn(min(chunk, args.total_steps - model.num_timesteps),
                    reset_num_timesteps=False)
        seconds += time.perf_counter() - start
        done = model.num_timesteps >= args.total_steps
        evaluate_both("after" if done else f"at {model.num_timesteps}")
    print(f"learn({args.total_steps}) ran {model.num_timesteps} steps in {seconds:.0f} s "
          f"(torch threads: {args.threads})")


if __name__ == "__main__":
    main()
