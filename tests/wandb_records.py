"""An offline wandb run read back: the records of a ``run-<id>.wandb`` file, without a wandb server or its Python
reader (wandb >= 0.19 writes the file from its Go core and no longer ships ``wandb.sdk.internal.datastore``).

The file is wandb's LevelDB-style log: a 7-byte header (``:W&B``, magic 0xBEE1, version 0), then 32 KiB blocks of
chunks, each a 7-byte header (CRC32 ``<I``, length ``<H``, type ``B``: 1 full, 2 first, 3 middle, 4 last) and its
bytes; a block's tail shorter than a chunk header is zero padding. A record (one ``wandb_internal_pb2.Record``) is a
full chunk or a first, middles and a last chunk joined.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any, Iterator

BLOCK = 32 * 1024
CHUNK_HEADER = 7
FULL, FIRST, MIDDLE, LAST = 1, 2, 3, 4


def record_bytes(path: Path) -> Iterator[bytes]:
    """Each record's serialized protobuf, in the order written."""
    data = path.read_bytes()
    ident, magic, version = struct.unpack("<4sHB", data[:7])
    if (ident, magic, version) != (b":W&B", 0xBEE1, 0):
        raise ValueError(f"{path} is not a wandb log (header {ident!r} {magic:#x} {version})")
    pos, pending = 7, b""
    while pos + CHUNK_HEADER <= len(data):
        if BLOCK - pos % BLOCK < CHUNK_HEADER:  # the block's padding
            pos += BLOCK - pos % BLOCK
            continue
        _crc, length, kind = struct.unpack("<IHB", data[pos:pos + CHUNK_HEADER])
        if kind == 0 and length == 0:  # zeros past the last record
            break
        chunk = data[pos + CHUNK_HEADER:pos + CHUNK_HEADER + length]
        pos += CHUNK_HEADER + length
        if kind == FULL:
            yield chunk
        elif kind == FIRST:
            pending = chunk
        elif kind == MIDDLE:
            pending += chunk
        elif kind == LAST:
            yield pending + chunk
            pending = b""
        else:
            raise ValueError(f"{path}: unknown chunk type {kind} at byte {pos}")


def read_run(path: Path) -> dict[str, Any]:
    """``{"run_id", "config": {key: value}, "history": [{key: value} per logged step]}`` of one offline run."""
    from wandb.proto import wandb_internal_pb2 as pb

    run: dict[str, Any] = {"run_id": None, "config": {}, "history": []}
    for raw in record_bytes(path):
        record = pb.Record()
        record.ParseFromString(raw)
        kind = record.WhichOneof("record_type")
        if kind == "run":
            run["run_id"] = record.run.run_id
            run["config"].update(_items(record.run.config.update))
        elif kind == "config":
            run["config"].update(_items(record.config.update))
        elif kind == "history":
            run["history"].append(_items(record.history.item))
    return run


def _items(items: Any) -> dict[str, Any]:
    """Protobuf ``{key or nested_key, value_json}`` items as a dict of decoded values."""
    return {item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in items}
