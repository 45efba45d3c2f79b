"""Stick input sources and the stick reader node."""
