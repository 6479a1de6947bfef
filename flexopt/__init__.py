"""flexopt: rest-to-rest motion of planar multi-link flexible manipulators through backward recursion."""

__version__ = "0.1.0"
