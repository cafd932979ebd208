"""A run's stateful components: the rollout worker, the SAC and reward learners, and the `Builder` that makes
them from the config. Plain classes that know nothing of Ray: `runtime/serial.py` calls them in one process,
`runtime/ray_actors.py` holds each in a Ray actor.
"""
