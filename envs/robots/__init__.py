"""Robots of the space-robot environments."""
