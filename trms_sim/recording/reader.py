"""Read a recording back with ``rerun.chunk.RrdReader``.

Every scalar series, the other components, the static data, the provenance and the blueprint.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader

from trms_sim.recording.encode import SCALAR
from trms_sim.recording.schema import TIMELINE

__all__ = [
    "RecordingContents",
    "list_entities",
    "read_contents",
    "read_provenance",
    "read_recording",
]


@dataclass
class RecordingContents:
    """Everything :func:`read_contents` found in an ``.rrd`` file.

    Attributes:
        scalars: entity path -> (times [s], values); values shape (k,) or (k, ncols).
        components: (entity path, component) -> (times [s], values) for every other temporal
            component, e.g. ``("world/yaw_frame", "Transform3D:quaternion")`` -> (k, 4) xyzw.
        static: entity path -> component -> list of values (the latest static write).
        entities: every entity path (no leading ``/``), sorted, recording properties excluded.
        provenance: ``meta/run`` JSON plus ``config_toml`` (the text of ``meta/config``).
        blueprint: one dict per blueprint view: ``name``, ``class``, ``contents`` (queries).
        application_id: the recording's application id.
        recording_id: the recording's id.
    """

    scalars: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    components: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    static: dict[str, dict[str, list[Any]]] = field(default_factory=dict)
    entities: list[str] = field(default_factory=list)
    provenance: dict[str, Any] = field(default_factory=dict)
    blueprint: list[dict[str, Any]] = field(default_factory=list)
    application_id: str = ""
    recording_id: str = ""


def _list_values(col: pa.Array) -> np.ndarray:
    """Convert a list<...> column to a (k,), (k, n) or (k, n, w) numpy array."""
    out: np.ndarray
    if pa.types.is_list(col.type) or pa.types.is_large_list(col.type):
        lengths = col.value_lengths().to_numpy(zero_copy_only=False)
        inner = col.flatten()
        if pa.types.is_fixed_size_list(inner.type):
            w = inner.type.list_size
            flat = inner.flatten().to_numpy(zero_copy_only=False).reshape(-1, w)
        else:
            flat = inner.to_numpy(zero_copy_only=False)
        if len(lengths) and np.all(lengths == 1):
            out = flat
        elif len(lengths) and np.all(lengths == lengths[0]):
            out = flat.reshape(len(lengths), int(lengths[0]), *flat.shape[1:])
        else:
            out = np.array(col.to_pylist(), dtype=object)
        return out
    out = col.to_numpy(zero_copy_only=False)
    return out


def _concat(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate (times, values) parts in file order and sort by time (stable)."""
    t = np.concatenate([p[0] for p in parts])
    v = np.concatenate([p[1] for p in parts])
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


def _last_row(rb: pa.RecordBatch) -> tuple[int, int]:
    """(index, key) of the newest row: row ids start with big-endian nanoseconds."""
    raw = rb.column(0).cast(pa.binary()).to_pylist()
    keys = [int.from_bytes(r, "big") for r in raw]
    i = int(np.argmax(keys))
    return i, keys[i]


def read_contents(path: str | Path) -> RecordingContents:
    """Read an ``.rrd`` file written by :class:`Recorder` (works on files closed early too).

    Args:
        path: the ``.rrd`` file.

    Returns:
        A :class:`RecordingContents` (times in seconds of the ``time`` timeline).
    """
    reader = RrdReader(Path(path))
    out = RecordingContents()
    stores = reader.recordings()
    if stores:
        out.application_id, out.recording_id = stores[0].application_id, stores[0].recording_id
    temporal: dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray]]] = {}
    static_rows: dict[tuple[str, str], tuple[int, list[Any]]] = {}
    entities: set[str] = set()
    for chunk in reader.stream():
        ent = chunk.entity_path.lstrip("/")
        if ent.startswith("__properties"):
            continue
        entities.add(ent)
        rb = chunk.to_record_batch()
        if chunk.is_static:
            _read_static(ent, rb, static_rows)
        elif TIMELINE in rb.schema.names:
            _read_temporal(ent, rb, temporal)
    _fill(out, temporal, static_rows)
    out.entities = sorted(entities)
    text = "TextDocument:text"
    run = out.static.get("meta/run", {}).get(text)
    if run:
        out.provenance.update(json.loads(run[0]))
    cfg = out.static.get("meta/config", {}).get(text)
    if cfg:
        out.provenance["config_toml"] = cfg[0]
    out.blueprint = _read_blueprint(reader)
    return out


def _fill(
    out: RecordingContents,
    temporal: dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray]]],
    static_rows: dict[tuple[str, str], tuple[int, list[Any]]],
) -> None:
    """Put the gathered series (scalars apart) and static rows into ``out``."""
    for (ent, comp), parts in temporal.items():
        tv = _concat(parts)
        if comp == SCALAR.component:
            out.scalars[ent] = tv
        else:
            out.components[(ent, comp)] = tv
    for (ent, comp), (_, vals) in static_rows.items():
        out.static.setdefault(ent, {})[comp] = vals


def _data_columns(rb: pa.RecordBatch) -> Iterator[tuple[int, str]]:
    """Yield (column index, component name) of a chunk's data columns."""
    for j, f in enumerate(rb.schema):
        if (f.metadata or {}).get(b"rerun:kind") != b"data":
            continue
        yield j, f.metadata.get(b"rerun:component", f.name.encode()).decode()


def _read_static(
    ent: str, rb: pa.RecordBatch, static_rows: dict[tuple[str, str], tuple[int, list[Any]]]
) -> None:
    """Keep a static chunk's last row per component, the newest write winning."""
    if rb.num_rows == 0:
        return
    last, row_key = _last_row(rb)
    for j, comp in _data_columns(rb):
        key = (ent, comp)
        # Static data can be rewritten (meta/run at finish): the newest write wins.
        if key not in static_rows or row_key >= static_rows[key][0]:
            static_rows[key] = (row_key, rb.column(j)[last].as_py())


def _read_temporal(
    ent: str,
    rb: pa.RecordBatch,
    temporal: dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray]]],
) -> None:
    """Append a temporal chunk's (times [s], values) per component."""
    t = rb.column(TIMELINE).cast(pa.int64()).to_numpy(zero_copy_only=False) * 1e-9
    for j, comp in _data_columns(rb):
        temporal.setdefault((ent, comp), []).append((t, _list_values(rb.column(j))))


def _read_blueprint(reader: RrdReader) -> list[dict[str, Any]]:
    """Return the views of the file's (last) blueprint: name, class, contents queries."""
    stores = reader.blueprints()
    if not stores:
        return []
    views: dict[str, dict[str, Any]] = {}
    for chunk in reader.stream(store=stores[-1]):
        ent = chunk.entity_path.lstrip("/")
        if not ent.startswith("view/"):
            continue
        vid = ent.split("/")[1]
        view = views.setdefault(vid, {"name": None, "class": None, "contents": []})
        rb = chunk.to_record_batch()
        for j, f in enumerate(rb.schema):
            if (f.metadata or {}).get(b"rerun:kind") != b"data":
                continue
            comp = (f.metadata or {}).get(b"rerun:component", b"").decode()
            val = rb.column(j)[rb.num_rows - 1].as_py() if rb.num_rows else None
            val = val[0] if isinstance(val, list) and len(val) == 1 else val
            if comp.endswith(":display_name"):
                view["name"] = val
            elif comp.endswith(":class_identifier"):
                view["class"] = val
            elif comp.endswith(":query"):
                view["contents"] = list(val) if isinstance(val, list) else [val]
    return list(views.values())


def read_recording(path: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Read every scalar entity of an ``.rrd`` file.

    Args:
        path: the ``.rrd`` file.

    Returns:
        Entity path (no leading ``/``) -> (times [s], values), sorted by time; values have shape
        (k,) for one series or (k, ncols). Units as in :data:`ENTITIES`.
    """
    return read_contents(path).scalars


def list_entities(path: str | Path) -> list[str]:
    """Return every entity path of an ``.rrd`` file (no leading ``/``), sorted."""
    return read_contents(path).entities


def read_provenance(path: str | Path) -> dict[str, Any]:
    """Return the run facts of an ``.rrd`` file: ``meta/run`` JSON plus ``config_toml``."""
    return read_contents(path).provenance
