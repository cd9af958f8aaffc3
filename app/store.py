"""The result store: a result as a compact JSON summary and an HDF5 file of its frames' fields.

`write_result(result, path)` writes a solve's result (`app.results`, fields inline) as two files: at `path`
the summary, a version-2 document (`"schema": 2`: every key of the result but the frames' `displacements`,
plus `store`, which names the store file and carries its size, SHA-256 and id), and beside it the store,
`path` with the suffix `.h5` (`store_path`). `open_store(path)` opens either form of a document for reading
frame by frame: `summary`, `n_frames` and `frame(k)`, the fields of frame k, read from the store on demand
(one HDF5 chunk per frame, so frame k costs the same at k = 5 or 5,000); a version-1 document, fields inline,
opens the same way. `load_result(path)` is the whole typed result, fields inline, as the solve returned it.

The HDF5 layout (docs/reference/result-files.md): the root's attributes `format` ("softgrasp-result-store"),
`version` (1), `id` (the summary's `store.id`) and `analysis`; the dataset `frames/displacements`, float64,
(frames, nodes, dimension) m, in chunks of one frame, gzip level 1 after the byte shuffle (lossless: the
numbers are the solver's, bit for bit).

A store that is missing or is not its summary's (its size, id, SHA-256 or shape differ) is refused with a
`StoreError` naming the file.
"""

from __future__ import annotations

import hashlib
import os
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import h5py
import numpy as np

from app.results import (
    INLINE_SCHEMA_VERSION,
    RESULT_SCHEMA_VERSION,
    FixedContactsResult,
    FrictionalFrame,
    FrictionalResult,
    PickupFrame,
    PickupResult,
    Result,
    ResultError,
    StoreReference,
    parse_result,
)

STORE_FORMAT = "softgrasp-result-store"
STORE_VERSION = 1
STORE_SUFFIX = ".h5"
DISPLACEMENTS = "frames/displacements"
COMPRESSION = {"compression": "gzip", "compression_opts": 1, "shuffle": True}
"""gzip level 1 after the byte shuffle: float64 displacement fields shrink by about 10 % at any level
(docs/benchmarks/store.md); level 1 costs the least time. gzip rather than lzf: every HDF5 reader has it."""


class StoreError(ResultError):
    """A store file that is missing, unreadable or not its summary's; the message names the file."""


@dataclass(frozen=True, eq=False)
class FrameFields:
    """The fields of one frame: `displacements` (n, d) float64, m, one row per mesh node."""

    displacements: np.ndarray


def store_path(document: Path) -> Path:
    """Where the store of the result document at `document` goes: beside it, its suffix replaced by `.h5`."""
    path = document.with_suffix(STORE_SUFFIX)
    return path if path != document else document.with_name(document.name + STORE_SUFFIX)


def frames_of(result: Result) -> Sequence[FrictionalFrame | PickupFrame]:
    """The frames of a result (none for fixed contacts)."""
    return () if isinstance(result, FixedContactsResult) else result.frames


def field_shape(result: FrictionalResult | PickupResult) -> tuple[int, int]:
    """(nodes, dimension) of each frame's displacements: the mesh's node array."""
    return len(result.mesh.nodes), len(result.mesh.nodes[0])


def file_sha256(path: Path) -> str:
    with path.open("rb") as stream:
        return hashlib.file_digest(stream, "sha256").hexdigest()


# --------------------------------------------------------------------------- writing


class StoreWriter:
    """Writes a store frame by frame, each frame as it comes (memory: one frame): `append` each frame's
    fields, then `close`, which returns the reference the summary carries. Use it as a context manager;
    an exception inside leaves the file closed, not referenced."""

    def __init__(self, path: Path, analysis: str, n_nodes: int, dimension: int) -> None:
        self.path = path
        self.id = uuid.uuid4().hex
        self.n_frames = 0
        self._file = h5py.File(path, "w")
        self._file.attrs.update({"format": STORE_FORMAT, "version": STORE_VERSION, "id": self.id, "analysis": analysis})
        # track_times=False: two stores of the same result differ only in their id.
        self._displacements = self._file.create_dataset(
            DISPLACEMENTS,
            shape=(0, n_nodes, dimension),
            maxshape=(None, n_nodes, dimension),
            dtype="<f8",
            chunks=(1, n_nodes, dimension),
            track_times=False,
            **COMPRESSION,
        )

    def append(self, fields: FrameFields) -> None:
        """Write the next frame's fields; refuses (ValueError) an array not of the store's (n, d) shape."""
        displacements = np.asarray(fields.displacements, dtype=np.float64)
        expected = self._displacements.shape[1:]
        if displacements.shape != expected:
            raise ValueError(f"frame {self.n_frames}: displacements of shape {displacements.shape}, not {expected}")
        self._displacements.resize(self.n_frames + 1, axis=0)
        self._displacements[self.n_frames] = displacements
        self.n_frames += 1

    def close(self) -> StoreReference:
        """Close the file; its reference: name, size, SHA-256 and id."""
        self._file.close()
        return StoreReference(file=self.path.name, size=self.path.stat().st_size, sha256=file_sha256(self.path), id=self.id)

    def __enter__(self) -> StoreWriter:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None, traceback: TracebackType | None) -> None:
        self._file.close()  # a no-op after close()


@dataclass(frozen=True)
class WrittenResult:
    """The files `write_result` wrote: the summary and its store (None for fixed contacts, which have no frames)."""

    document: Path
    store: Path | None


def write_result(result: Result, path: Path) -> WrittenResult:
    """Write `result` (fields inline, as `app.solve.solve_result` returns it) as its version-2 summary at
    `path` and its store at `store_path(path)`. A fixed-contacts result has no frames, hence no store: its
    summary is the whole result. Each file is written under a temporary name and renamed into place, the
    store first; raises OSError when a file cannot be written."""
    if isinstance(result, FixedContactsResult):
        write_text(path, summary_of(result, None).model_dump_json(indent=1))
        return WrittenResult(path, None)
    if result.store is not None:
        raise ValueError("write_result needs the frames' fields inline (a version-1 result), not a summary")
    final = store_path(path)
    partial = final.with_name(f".{final.name}.partial")
    try:
        with StoreWriter(partial, result.analysis, *field_shape(result)) as writer:
            for frame in result.frames:
                writer.append(FrameFields(np.asarray(frame.displacements, dtype=np.float64)))
            reference = writer.close()
        os.replace(partial, final)
    finally:
        partial.unlink(missing_ok=True)
    write_text(path, summary_of(result, reference.model_copy(update={"file": final.name})).model_dump_json(indent=1))
    return WrittenResult(path, final)


def write_text(path: Path, text: str) -> None:
    """`text` and a newline into `path`, written under a temporary name and renamed into place."""
    partial = path.with_name(f".{path.name}.partial")
    try:
        partial.write_text(text + "\n", encoding="utf-8")
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)


def summary_of(result: Result, reference: StoreReference | None) -> Result:
    """The version-2 summary of `result`: its frames without their fields, and the `reference` to its store."""
    if isinstance(result, FixedContactsResult):
        return result.model_copy(update={"schema_": RESULT_SCHEMA_VERSION})
    frames = [frame.model_copy(update={"displacements": None}) for frame in result.frames]
    return result.model_copy(update={"schema_": RESULT_SCHEMA_VERSION, "store": reference, "frames": frames})


def with_fields(summary: Result, fields: Sequence[FrameFields]) -> Result:
    """The version-1 result of `summary` with each frame's `fields` inline: what the solve returned."""
    if isinstance(summary, FixedContactsResult):
        return summary.model_copy(update={"schema_": INLINE_SCHEMA_VERSION})
    frames = [
        frame.model_copy(update={"displacements": list(map(tuple, frame_fields.displacements.tolist()))})
        for frame, frame_fields in zip(summary.frames, fields, strict=True)
    ]
    return summary.model_copy(update={"schema_": INLINE_SCHEMA_VERSION, "store": None, "frames": frames})


# --------------------------------------------------------------------------- reading


class ResultStore:
    """A result document opened for reading frame by frame: `summary` (the typed document: a version-2
    summary, or a version-1 document with the fields inline), `n_frames` and `frame(k)`. Close it, or use
    it as a context manager; `frame` after `close` raises ValueError."""

    def __init__(self, document: Path, summary: Result, store: Path | None, file: h5py.File | None) -> None:
        self.document = document
        self.summary = summary
        self.store = store
        self._file = file
        self._displacements = None if file is None else file[DISPLACEMENTS]
        self._closed = False

    @property
    def n_frames(self) -> int:
        return len(frames_of(self.summary))

    def frame(self, k: int) -> FrameFields:
        """The fields of frame `k` (0 ≤ k < n_frames; IndexError otherwise), read from the store."""
        if self._closed:
            raise ValueError(f"{self.document}: the result store is closed")
        if not 0 <= k < self.n_frames:
            raise IndexError(f"frame {k}: {self.document} has {self.n_frames} frames")
        if self._displacements is None:
            return FrameFields(np.asarray(frames_of(self.summary)[k].displacements, dtype=np.float64))
        return FrameFields(self._displacements[k])

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
        self._closed = True

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None, traceback: TracebackType | None) -> None:
        self.close()


def read_document(path: Path) -> Result:
    """The typed result document at `path`; ResultError naming the file when it cannot be read or is invalid."""
    try:
        text = path.read_bytes()
    except OSError as error:
        raise ResultError(f"{path}: {error.strerror or error}") from None
    try:
        return parse_result(text)
    except ResultError as error:
        raise ResultError(f"{path}: {error}") from None


def open_store(path: Path, *, verify: bool = True) -> ResultStore:
    """Open the result document at `path` (either form) for reading frame by frame.

    A version-2 summary's store must be the one it names: present beside it, of its size, id and frames'
    shape, and (with `verify`, the default) of its SHA-256, which reads the whole file once; otherwise
    StoreError naming the store file. An unreadable or invalid document raises ResultError naming it.
    """
    summary = read_document(path)
    if isinstance(summary, FixedContactsResult) or summary.store is None:
        return ResultStore(path, summary, None, None)
    store, file = open_store_file(path, summary.store, (len(summary.frames), *field_shape(summary)), verify=verify)
    return ResultStore(path, summary, store, file)


def open_store_file(path: Path, reference: StoreReference, shape: tuple[int, int, int], *, verify: bool = True) -> tuple[Path, h5py.File]:
    """The store that the summary at `path` names by `reference`, open for reading, after the checks of
    `open_store` (`shape`: the summary's (frames, nodes, dimension)); for a reader that has the summary's
    parts without its typed frames (`app.lazy_result`). Returns the store's path and its open file."""
    store = path.parent / reference.file
    if not store.is_file():
        raise StoreError(f"{store}: no such file; {path} keeps its frames' fields there")
    size = store.stat().st_size
    if size != reference.size:
        raise StoreError(f"{store}: {size} bytes, not the {reference.size} of the store {path} names: it is another result's store")
    try:
        file = h5py.File(store, "r")
    except OSError:
        raise StoreError(f"{store}: not an HDF5 file; {path} keeps its frames' fields there") from None
    try:
        check_store(file, store, path, shape, reference)
        if verify and file_sha256(store) != reference.sha256:
            raise StoreError(f"{store}: its SHA-256 is not the one {path} names: the file was changed or damaged")
    except BaseException:
        file.close()
        raise
    return store, file


def check_store(file: h5py.File, store: Path, document: Path, expected: tuple[int, int, int], reference: StoreReference) -> None:
    """Refuse (StoreError naming `store`) a store that is not of this format or not the one `document` names
    (`expected`: its (frames, nodes, dimension))."""
    attributes = file.attrs
    if attributes.get("format") != STORE_FORMAT or attributes.get("version") != STORE_VERSION:
        raise StoreError(f"{store}: not a softgrasp result store of version {STORE_VERSION}")
    if attributes.get("id") != reference.id:
        raise StoreError(f"{store}: store id {attributes.get('id')}, not the {reference.id} {document} names: it is another result's store")
    dataset = file.get(DISPLACEMENTS)
    if not isinstance(dataset, h5py.Dataset) or dataset.shape != expected or dataset.dtype != np.float64:
        shape = getattr(dataset, "shape", None)
        raise StoreError(
            f"{store}: {DISPLACEMENTS} has shape {shape}, not {expected} (frames, nodes, dimension) float64 as {document} says"
        )


def load_result(path: Path, *, verify: bool = True) -> Result:
    """The whole typed result of the document at `path`, fields inline (version 1), as the solve returned it:
    a version-2 summary is joined with its store's frames (see `open_store` for what is refused)."""
    with open_store(path, verify=verify) as store:
        if store.summary.schema_ == INLINE_SCHEMA_VERSION:
            return store.summary
        return with_fields(store.summary, [store.frame(k) for k in range(store.n_frames)])
