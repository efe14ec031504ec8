"""Reel, the annotator of episode bags.

SKELETON: only ``reel_annotator.app`` exists so far; it opens a window saying that the annotator
is not implemented yet. The Qt-free bag model and annotation store and the timeline GUI come later.
"""

__version__ = '0.1.0'
