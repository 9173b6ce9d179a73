"""gpcd — a real-time GPC controller daemon for an inertia-wheel inverted pendulum.

After Chemori & Touati, "Predictive control for the stabilization of a fast mechatronic
system" (2013). The numerics live in :mod:`gpcd.model` (paper §2) and :mod:`gpcd.gpc` (§3).
"""

__version__ = "0.1.0"
