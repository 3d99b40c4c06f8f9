"""Register a LeRobot dataset with the pipeline, like any RLDS dataset.

A LeRobot dataset's config is an ordinary registry config (``image_obs_keys``, ``state_obs_keys``,
``state_encoding``, ``action_encoding``, and the optional ``action_normalization_mask``, ``drop_first_transition``,
``filter_noops``, ``rotate_images_180``) plus:

* ``format: "lerobot"``;
* where the data is: ``lerobot_root`` (a folder; relative paths are under the trainer's data root) or ``repo_id``
  (a hub id, found offline in ``$HF_LEROBOT_HOME`` or the ``huggingface_hub`` cache; ``revision`` and
  ``hub_cache_dir`` optional); with neither, the folder ``<data root>/<dataset name>``;
* feature names as in ``meta/info.json``: the cameras in ``image_obs_keys`` (``video`` or ``image`` features), the
  state in ``state_obs_keys``, the action in ``action_keys`` (default ``["action"]``; several are concatenated);
  ``derived_keys`` lists keys the standardization transform adds (not checked against the dataset);
* optional: ``tolerance_s`` (1e-4), ``video_backend`` (``"pyav"`` or ``"torchcodec"``), ``decoder_threads`` (1),
  ``frame_encoding`` (``"png"`` or ``"bmp"``: how decoded frames wait in the shuffle buffer; see :mod:`.reader`),
  ``use_meta_stats`` (seed our statistics from ``meta/stats.json``; see :mod:`.statistics`).

The standardization transform sees the raw trajectory of :mod:`.reader` and maps it to the 7-D end-effector (or
any N-D) convention, in TensorFlow, as RLDS transforms do. Example (a dataset module named by the trainer's
``--dataset_modules``)::

    from prismatic.vla.datasets.lerobot import register_lerobot_dataset
    from prismatic.vla.datasets.oxe import register_mixture

    register_lerobot_dataset("my_so100", repo_id="me/so100_pick", cameras={"primary": "observation.images.top",
                             "wrist": "observation.images.wrist"}, state=["observation.state"])
    register_mixture("bridge_and_so100", [("bridge_orig", 1.0), ("my_so100", 1.0)])
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Optional, Sequence

from prismatic.vla.datasets.oxe.registry import ActionEncoding, StateEncoding, register_dataset

FORMAT = "lerobot"


def identity_transform(traj: dict[str, Any]) -> dict[str, Any]:
    """The transform of a dataset whose features are already in the pipeline's convention."""
    return traj


def lerobot_config(
    *,
    root: Optional[str] = None,
    repo_id: Optional[str] = None,
    cameras: Mapping[str, Optional[str]],
    state: Sequence[Optional[str]] = (),
    action: Sequence[str] = ("action",),
    state_encoding: StateEncoding = StateEncoding.NONE,
    action_encoding: ActionEncoding = ActionEncoding.EEF_POS,
    action_normalization_mask: Optional[Sequence[bool]] = None,
    **extra: Any,
) -> dict[str, Any]:
    """A registry config for a LeRobot dataset (see the module docstring)."""
    config: dict[str, Any] = {
        "format": FORMAT,
        "image_obs_keys": {"primary": None, "secondary": None, "wrist": None, **dict(cameras)},
        "state_obs_keys": list(state),
        "action_keys": list(action),
        "state_encoding": state_encoding,
        "action_encoding": action_encoding,
        **extra,
    }
    if root is not None:
        config["lerobot_root"] = str(root)
    if repo_id is not None:
        config["repo_id"] = repo_id
    if action_normalization_mask is not None:
        config["action_normalization_mask"] = [bool(m) for m in action_normalization_mask]
    return config


def register_lerobot_dataset(
    name: str,
    *,
    transform: Optional[Callable[[dict[str, Any]], dict[str, Any]]] = None,
    overwrite: bool = False,
    **config_kwargs: Any,
) -> dict[str, Any]:
    """Register LeRobot dataset ``name`` (``config_kwargs`` as :func:`lerobot_config`); returns its config."""
    config = lerobot_config(**config_kwargs)
    register_dataset(name, config, transform or identity_transform, overwrite=overwrite)
    return config
