"""The format-agnostic tf.data pipeline (CPU-only; TensorFlow is imported by the modules that need it, never here).

:mod:`.formats` declares what a storage format provides (:class:`~.formats.EpisodeSource`) and opens datasets by
their config's format; :mod:`.schema` is the common trajectory schema every format's raw trajectories are
standardized to; :mod:`.statistics` computes and caches their statistics and normalizes in the graph;
:mod:`.traj_transforms` / :mod:`.obs_transforms` chunk, flatten, decode and augment; :mod:`.dataset` builds one
dataset's stream or a weighted mixture from one :class:`~.config.DataConfig`; :mod:`.tf_setup` imports TensorFlow
hidden from the GPUs.
"""
