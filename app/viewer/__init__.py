"""The interactive viewer (viser): edit grasp scenarios in the browser and step through contact events.

The solver never imports this package. Layers: `scene_data` (what is drawn, dimension-agnostic) built by
adapters (`planar` for 2D documents); `shapes`, `picking` (pure NumPy); `scene` and `panels` (viser handles);
`session` (state, one writer thread); `server` (ViewerApp, ViewerConfig).
"""

from app.viewer.server import ViewerApp, ViewerConfig

__all__ = ["ViewerApp", "ViewerConfig"]
