"""Play demo episodes of the battle arena and say what happened.

    crlirl-arena --episodes 3 --out runs/arena_demo

Every unit chases by default (``--policy chase``: walk at the nearest enemy and strike when
close, a few lines of numpy on the observation); ``--policy random`` makes them act at
random. The arena is the default game. Prints the score, damage and healing of each episode
and the simulation speed, and writes an animated GIF of the first episode.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from PIL import Image

from arena import OBSERVATION_NAMES, VectorArena
from arena.atomic import atomic_write
from arena.cli import prog_name
from arena.render import render_arena

_ENEMY_D = [OBSERVATION_NAMES.index(f"Enemy{i}Distance") for i in (1, 2, 3)]


def chase_actions(obs: np.ndarray) -> np.ndarray:
    """Focus the nearest enemy, chase it hard and strike when it is close."""
    nearest = np.argmin(obs[:, _ENEMY_D], axis=1)
    acts = np.zeros((len(obs), 5), np.int64)
    acts[:, 0] = 4
    acts[:, 1] = 2
    acts[:, 2] = 4
    acts[:, 3] = np.where(obs[:, _ENEMY_D].min(axis=1) < 0.07, 1, 0)
    acts[:, 4] = 5 + nearest
    return acts


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog=prog_name("arena", "crlirl-arena"), description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=3, help="episodes to play (default 3)")
    p.add_argument("--arenas", type=int, default=1, help="arenas stepped together (default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the spawns and actions")
    p.add_argument("--policy", choices=["chase", "random"], default="chase",
                   help="how the units act: chase (the nearest enemy, striking when "
                        "close; the default) or random")
    p.add_argument("--out", type=Path, default=Path("runs/arena_demo"),
                   help="folder for the GIF of the first episode")
    p.add_argument("--no-gif", action="store_true", help="do not write the GIF")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.arenas < 1:
        p.error("--episodes and --arenas must be at least 1")

    env = VectorArena(args.arenas, seed=args.seed)
    rng = np.random.default_rng(args.seed)
    obs = env.reset()
    frames = []
    print(f"{'episode':>7} {'arena':>5} {'home':>5} {'away':>5} {'damage':>7} {'healed':>7}"
          f" {'deaths':>6}")
    steps, start = 0, time.perf_counter()
    for episode in range(args.episodes):
        damage = np.zeros(args.arenas)
        healed = np.zeros(args.arenas)
        deaths = np.zeros(args.arenas)
        for _ in range(env.config.max_steps):
            if args.policy == "chase":
                acts = chase_actions(obs)
            else:
                acts = rng.integers(0, env.action_nvec, size=(env.num_agents, 5))
            if episode == 0 and not args.no_gif:
                frames.append(render_arena(env.state, 0, env.config, size=320))
            batch = env.step(acts)
            ev = batch.info["events"]
            damage += ev.damage_dealt.sum(axis=1)
            healed += ev.hp_healed.sum(axis=1)
            deaths += ev.died[:, :6].sum(axis=1)
            obs = batch.obs
            steps += 1
        score = batch.info["final_state"].score
        for i in range(args.arenas):
            print(f"{episode:>7} {i:>5} {score[i, 0]:>5.0f} {score[i, 1]:>5.0f}"
                  f" {damage[i]:>7.0f} {healed[i]:>7.0f} {deaths[i]:>6.0f}")
    elapsed = time.perf_counter() - start
    print(f"{steps * env.num_agents / elapsed:,.0f} unit-steps/s "
          f"({steps} env steps of {args.arenas} arena(s), rendering included)")
    if frames:
        args.out.mkdir(parents=True, exist_ok=True)
        path = args.out / "episode0.gif"
        images = [Image.fromarray(f) for f in frames]
        atomic_write(path, lambda f: images[0].save(
            f, format="GIF", save_all=True, append_images=images[1:], duration=133, loop=0))
        print(f"wrote {path} ({len(frames)} frames)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
