"""Collectors: whole imagined episodes of a frozen policy."""

from torchrl_bmbrl.collectors.imagined_episodes import ImaginedEpisodeCollector, episode_collector_unsupported

__all__ = ["ImaginedEpisodeCollector", "episode_collector_unsupported"]
