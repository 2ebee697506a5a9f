"""Figures of every stage, drawn with matplotlib's non-interactive backend (files, no screen).

Import ``plt`` from here so that the backend is chosen once, before pyplot loads.
"""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt

__all__ = ["plt"]
