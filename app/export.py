"""ParaView exports of a result: its mesh and every frame's fields as a time series (meshio).

`export_result(store, "xdmf" | "vtu", path)` reads an opened result (`app.store.open_store`) frame by frame
and writes either an XDMF time series, `path` (.xdmf, XML) with its heavy data in the HDF5 file
`heavy_data_path(path)` beside it, or a ParaView collection, `path` (.pvd), naming one VTU file per frame in
the folder `frames_folder(path)`. Both open in ParaView with its time slider.

The points are the mesh's nodes at rest (a 2D result lies in the plane z = 0; ParaView's Warp By Vector
with `displacement` deforms it) and the cells its triangles (2D) or tetrahedra (3D). Point data of every
frame, vectors with three components (z = 0 in 2D):

- `displacement` (n, 3) m;
- `contact_force` (n, 3) N: the force on the object at each contact node (summed over the bodies touching
  it), zero elsewhere;
- `contact_mode` (n,) int32: `CONTACT_MODES`, 0 free, 1 stick, 2 slide (slide if any body slides there).

The time of frame k is k: a frame's parameter restarts with each phase (the JSON summary has each frame's
phase and parameter).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Literal
from xml.etree import ElementTree

import h5py
import meshio
import numpy as np

from app.results import FixedContactsResult, FrictionalFrame, FrictionalResult, PickupFrame, PickupResult
from app.store import FrameFields, ResultStore

ExportFormat = Literal["xdmf", "vtu"]
EXPORT_SUFFIXES: dict[str, str] = {"xdmf": ".xdmf", "vtu": ".pvd"}
CONTACT_MODES = {"free": 0, "stick": 1, "slide": 2}


class ExportError(ValueError):
    """A result that cannot be exported, or an export that would overwrite the result's own files."""


def default_export_path(document: Path, export_format: ExportFormat) -> Path:
    """Beside the result document, its suffix replaced by .xdmf or .pvd."""
    return document.with_suffix(EXPORT_SUFFIXES[export_format])


def heavy_data_path(xdmf: Path) -> Path:
    """The HDF5 file of an XDMF export's arrays: its name and `.h5` (never the result's store, `<stem>.h5`)."""
    return xdmf.with_name(xdmf.name + ".h5")


def frames_folder(pvd: Path) -> Path:
    """The folder of a PVD export's VTU files: `<stem>_frames` beside it."""
    return pvd.with_name(pvd.stem + "_frames")


def export_paths(export_format: ExportFormat, path: Path) -> tuple[Path, Path]:
    """What an export to `path` writes: the XDMF file and its heavy data, or the PVD file and its frames' folder."""
    return (path, heavy_data_path(path)) if export_format == "xdmf" else (path, frames_folder(path))


def export_result(store: ResultStore, export_format: ExportFormat, path: Path) -> tuple[Path, Path]:
    """Write the opened result `store` to `path` as an XDMF time series or a PVD collection of VTU files;
    returns `export_paths`. Raises ExportError for a result without a mesh and frames (fixed contacts) or
    an export that would overwrite the result's document or store, OSError when a file cannot be written."""
    summary = store.summary
    if isinstance(summary, FixedContactsResult):
        raise ExportError("a fixed_contacts result has no mesh or frames to export")
    written = export_paths(export_format, path)
    own = {store.document.resolve(), *([store.store.resolve()] if store.store is not None else [])}
    for target in written:
        if target.resolve() in own:
            raise ExportError(f"{target}: is the result's own file; export elsewhere (-o)")
    points, cells = mesh_points(summary), mesh_cells(summary)
    frames = (frame_point_data(frame, store.frame(k)) for k, frame in enumerate(summary.frames))
    if export_format == "xdmf":
        write_xdmf(path, points, cells, frames)
    else:
        write_pvd(path, points, cells, frames)
    return written


def mesh_points(result: FrictionalResult | PickupResult) -> np.ndarray:
    """(n, 3) node positions at rest, m (z = 0 in 2D)."""
    return padded(np.asarray(result.mesh.nodes, dtype=np.float64))


def mesh_cells(result: FrictionalResult | PickupResult) -> list[tuple[str, np.ndarray]]:
    if isinstance(result, FrictionalResult):
        return [("triangle", np.asarray(result.mesh.triangles, dtype=np.int64))]
    return [("tetra", np.asarray(result.mesh.tets, dtype=np.int64))]


def padded(vectors: np.ndarray) -> np.ndarray:
    """(n, 3) of (n, 2) or (n, 3) vectors: ParaView draws and warps by three-component vectors."""
    out = np.zeros((len(vectors), 3))
    out[:, : vectors.shape[1]] = vectors
    return out


def frame_point_data(frame: FrictionalFrame | PickupFrame, fields: FrameFields) -> dict[str, np.ndarray]:
    """A frame's point data: displacement, contact force and contact mode per node (see the module docstring)."""
    displacements = fields.displacements
    force = np.zeros_like(displacements)
    mode = np.zeros(len(displacements), dtype=np.int32)
    for body in frame.bodies.values():
        for contact in body.contacts:
            force[contact.node] += contact.force
            mode[contact.node] = max(mode[contact.node], CONTACT_MODES[contact.mode])
    return {"displacement": padded(displacements), "contact_force": padded(force), "contact_mode": mode}


class HeavyDataBeside(meshio.xdmf.TimeSeriesWriter):
    """meshio's XDMF time-series writer with its heavy data at `heavy_data_path`: meshio 5.3.5 opens it in the
    current folder (nschloe/meshio#1442) and names it `<stem>.h5`, which would be the result's own store."""

    def __enter__(self) -> HeavyDataBeside:
        self.h5_filename = str(heavy_data_path(self.filename))
        self.h5_file = h5py.File(self.h5_filename, "w")
        return self


def write_xdmf(path: Path, points: np.ndarray, cells: list[tuple[str, np.ndarray]], frames: Iterator[dict[str, np.ndarray]]) -> None:
    """An XDMF temporal collection at `path`: the mesh once, then each frame's point data at time k."""
    with HeavyDataBeside(path) as writer:
        writer.write_points_cells(points, cells)
        for k, point_data in enumerate(frames):
            writer.write_data(k, point_data=point_data)


def write_pvd(path: Path, points: np.ndarray, cells: list[tuple[str, np.ndarray]], frames: Iterator[dict[str, np.ndarray]]) -> None:
    """A ParaView collection at `path` naming one VTU file per frame (timestep k) in `frames_folder(path)`;
    VTU files of an earlier export there are removed first."""
    folder = frames_folder(path)
    folder.mkdir(exist_ok=True)
    for stale in folder.glob(f"{path.stem}_*.vtu"):
        stale.unlink()
    root = ElementTree.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    collection = ElementTree.SubElement(root, "Collection")
    for k, point_data in enumerate(frames):
        file = folder / f"{path.stem}_{k:05d}.vtu"
        meshio.write(file, meshio.Mesh(points, cells, point_data=point_data), file_format="vtu")
        ElementTree.SubElement(collection, "DataSet", timestep=str(k), part="0", file=f"{folder.name}/{file.name}")
    ElementTree.indent(root)
    ElementTree.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
