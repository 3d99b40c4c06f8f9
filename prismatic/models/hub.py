"""Checkpoints on the Hugging Face Hub: a hub id (``openvla/openvla-7b``) wherever a checkpoint directory is taken,
and pushing an exported directory with a model card.

:func:`resolve_checkpoint` is the one place a path-or-id becomes a local directory: an existing directory is used
as it is; anything else of the form ``org/name`` (optionally ``org/name@revision``) is looked up in the local hub
cache first and downloaded only when it is absent there and the hub is reachable (``HF_HUB_OFFLINE=1`` forbids the
download). ``HF_HUB_OFFLINE``, ``HF_HUB_CACHE`` and ``HF_HOME`` are read when called, not when imported.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

#: ``org/name`` or ``org/name@revision`` (the hub's repository names: letters, digits, ``-``, ``_``, ``.``)
HUB_ID = re.compile(r"^(?P<repo>[A-Za-z0-9][\w.-]*/[A-Za-z0-9][\w.-]*)(?:@(?P<revision>[\w./-]+))?$")
CARD_FILE = "README.md"
STATISTICS_FILE = "dataset_statistics.json"


def hub_offline() -> bool:
    """``HF_HUB_OFFLINE`` as huggingface_hub reads it (1/ON/YES/TRUE), at call time."""
    from huggingface_hub import constants

    return os.environ.get("HF_HUB_OFFLINE", "").strip().upper() in {"1", "ON", "YES", "TRUE"} or bool(
        constants.HF_HUB_OFFLINE)


def hub_cache_dir() -> Path:
    """The hub cache: ``HF_HUB_CACHE``, else ``HF_HOME/hub``, else huggingface_hub's default."""
    from huggingface_hub import constants

    if os.environ.get("HF_HUB_CACHE"):
        return Path(os.environ["HF_HUB_CACHE"]).expanduser()
    if os.environ.get("HF_HOME"):
        return Path(os.environ["HF_HOME"]).expanduser() / "hub"
    return Path(constants.HF_HUB_CACHE)


def parse_hub_id(value: str | os.PathLike) -> tuple[str, str | None] | None:
    """``(repo_id, revision)`` when ``value`` reads as a hub id, else None."""
    match = HUB_ID.match(str(value))
    return (match["repo"], match["revision"]) if match else None


def resolve_checkpoint(path_or_id: str | os.PathLike, local_files_only: bool | None = None) -> Path:
    """A local directory for a checkpoint directory or a hub id (local cache first, then the hub).

    ``local_files_only`` defaults to ``HF_HUB_OFFLINE``. A path that exists, or that cannot be a hub id, is
    returned unchanged (the caller's checks say what is wrong with it). A hub id absent from the cache (and, when
    offline, not downloadable) raises :class:`FileNotFoundError` naming the id and the cache directory.
    """
    path = Path(path_or_id)
    parsed = parse_hub_id(path_or_id)
    if path.exists() or parsed is None:
        return path
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import HfHubHTTPError, LocalEntryNotFoundError

    repo_id, revision = parsed
    cache = hub_cache_dir()
    offline = hub_offline() if local_files_only is None else local_files_only
    try:  # the cache first: no network call when the snapshot is there
        return Path(snapshot_download(repo_id, revision=revision, cache_dir=cache, local_files_only=True))
    except LocalEntryNotFoundError:
        if offline:
            raise FileNotFoundError(
                f"{str(path_or_id)!r} is neither a local directory nor a hub id in the local cache {cache} "
                f"(offline: HF_HUB_OFFLINE=1 or local_files_only); download it first with "
                f"`huggingface-cli download {repo_id}` while online, or pass a checkpoint directory") from None
    try:
        return Path(snapshot_download(repo_id, revision=revision, cache_dir=cache))
    except (HfHubHTTPError, LocalEntryNotFoundError, OSError) as error:
        raise FileNotFoundError(
            f"{str(path_or_id)!r} is neither a local directory nor a hub id that could be downloaded into {cache} "
            f"({type(error).__name__}: {error})") from error


def display_name(path_or_id: str | os.PathLike) -> str:
    """A hub id as it is, a directory as its absolute path (for logs and the server's model name)."""
    path = Path(path_or_id)
    return str(path_or_id) if not path.exists() and parse_hub_id(path_or_id) else os.path.abspath(path)


# === Pushing an exported checkpoint ===
def model_card(folder: str | os.PathLike, run_dir: str | os.PathLike | None = None, repo_id: str | None = None
               ) -> str:
    """A model card (the hub's ``README.md``) for an exported directory: the training run, its data mix and the
    ``unnorm_key`` choices (the dataset names in ``dataset_statistics.json``)."""
    folder = Path(folder)
    stats_file = folder / STATISTICS_FILE
    unnorm_keys = sorted(json.loads(stats_file.read_text())) if stats_file.is_file() else []
    run: dict[str, Any] = {}
    if run_dir is not None and (Path(run_dir) / "run_config.json").is_file():
        run = json.loads((Path(run_dir) / "run_config.json").read_text())
    vla = run.get("vla", {})
    name = repo_id or folder.name
    lines = [
        "---",
        "library_name: transformers",
        "tags: [robotics, vla, openvla]",
        "---",
        "",
        f"# {name}",
        "",
        ("An OpenVLA vision-language-action model in the released `openvla/openvla-7b` layout, exported by "
         "`scripts/export_hf.py`."),
        "",
        "## Training run",
        "",
        f"- run: `{run.get('run_id') or (Path(run_dir).name if run_dir is not None else 'unknown')}`",
        f"- experiment (`vla_id`): `{vla.get('vla_id', 'unknown')}`",
        f"- data mix: `{vla.get('data_mix', 'unknown')}`",
        (f"- stage: `{vla.get('stage', 'unknown')}`; action head: `{vla.get('action_head', 'unknown')}`, "
         f"chunk {vla.get('action_chunk', 'unknown')}"),
        f"- started from: `{run.get('pretrained_checkpoint') or vla.get('base_vlm', 'unknown')}`",
        f"- seed: {run.get('seed', 'unknown')}",
        "",
        "## `unnorm_key`",
        "",
        ("Pass one of these to `predict_action(..., unnorm_key=...)` to un-normalize actions with that dataset's "
         "statistics:"),
        "",
        *([f"- `{k}`" for k in unnorm_keys] or ["- (no dataset_statistics.json in the export)"]),
        "",
        "## Use",
        "",
        "```python",
        "from prismatic.models.checkpoint import load_checkpoint",
        "",
        f'model, processor = load_checkpoint("{name}")',
        "```",
        "",
    ]
    return "\n".join(lines)


def push_to_hub(folder: str | os.PathLike, repo_id: str, run_dir: str | os.PathLike | None = None,
                private: bool = False, commit_message: str | None = None) -> Any:
    """Write the model card into ``folder`` and upload the folder to the hub repository ``repo_id`` (created when
    missing); returns ``HfApi.upload_folder``'s result."""
    from huggingface_hub import HfApi

    folder = Path(folder)
    (folder / CARD_FILE).write_text(model_card(folder, run_dir, repo_id))
    api = HfApi()
    api.create_repo(repo_id, repo_type="model", private=private, exist_ok=True)
    return api.upload_folder(repo_id=repo_id, folder_path=str(folder), repo_type="model",
                             commit_message=commit_message or f"Upload {folder.name} (scripts/export_hf.py)")
