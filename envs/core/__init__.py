"""Simulator wrapper around a PyBullet client (panda-gym style)."""
