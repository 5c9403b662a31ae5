"""Bot policies for the battle arena and the self-play training of contextual policies."""

from selfplay.bots import BOTS, FrozenPolicy, HeuristicBot, Policy, RandomBot

__all__ = ["BOTS", "FrozenPolicy", "HeuristicBot", "Policy", "RandomBot"]
