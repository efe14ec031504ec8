"""Reel, the movie-reel annotator of episode bags (thesis Ch. 5, Fig 5.1 and 5.2).

Qt-free core: :mod:`~reel_annotator.bagmodel` (index-only bag model, decoding on demand),
:mod:`~reel_annotator.store` (the undoable annotation store and its autosave),
:mod:`~reel_annotator.sender` (``/reward_annotations`` and the export bag),
:mod:`~reel_annotator.timemap` (time <-> pixel mapping, ruler, zoom),
:mod:`~reel_annotator.session` (where a run's annotations live). Tests and demos record real
arm episodes in-process with :mod:`arm_sim.sample_run`.

GUI (PySide6 + pyqtgraph): :mod:`~reel_annotator.timeline` and
:mod:`~reel_annotator.timeline_items`, :mod:`~reel_annotator.playback`,
:mod:`~reel_annotator.annotation_panel`, :mod:`~reel_annotator.reward_plot`,
:mod:`~reel_annotator.views` (state views; domains register their own),
:mod:`~reel_annotator.loader` (the bag-opening worker thread),
:mod:`~reel_annotator.ros_publish` (publishing topics during playback),
:mod:`~reel_annotator.main_window`, :mod:`~reel_annotator.window_actions` and
:mod:`~reel_annotator.app` (the ``reel`` command).
"""

__version__ = '0.1.0'
