"""Particle-filter measurement front end: map views, batched HOG, similarities, the filter."""
from .filter import ParticleFilter, PfEstimate
from .hog import HogParams
from .similarity import make_similarity, weights_from_distances
from .views import MapViews

__all__ = [
           "HogParams",
           "MapViews",
           "ParticleFilter",
           "PfEstimate",
           "make_similarity",
           "weights_from_distances",
]
