"""Toolaware core: tool-aware collision avoidance for collaborative robot arms (no GUI imports)."""

__version__ = "0.1.0"
