"""distributed_irl: ReplayIRL social navigation learned from UCY pedestrian data."""

__version__ = "0.1.0"
