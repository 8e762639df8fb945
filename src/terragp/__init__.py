"""terragp: terrain traversability and terrain-aware motion from human demonstration.

Gaussian processes that know when they do not know. See the README for a tour.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
