"""Stateful shells around the pure cores; plain classes that know nothing of Ray.

`runtime/serial.py` calls them in one process; `runtime/ray_actors.py` wraps each in a Ray actor.
"""
