"""The synthetic camera (rendered with OpenCV from a WorldView and its map) and the debug views.

- camera.py: the pinhole camera, its mount on the ego, projection (CameraSpec, CameraPose).
- weather.py: the six weathers by name (WEATHERS, Weather.preset).
- scene.py: the static geometry of a map, built once per RoadMap (StaticScene), from:
  faces.py (the face table, face flags, ground layers, item classes), planar.py (plane
  geometry), builder.py (the rows and shapes a scene is packed from), roads.py (road surfaces and
  markings), signals.py (traffic lights and stop signs), scenery.py (buildings, trees, lamps).
- models.py: low-poly actor and obstacle models; paint.py: their stable per-id colours.
- polygons.py: batched culling, occlusion by buildings, near-plane clipping, projection.
- frame.py: culling and the frame's face table (static items near the cameras, actors in view).
- actors.py: actor instancing (models, palettes, one template gather, their lamps).
- lighting.py: the light model (sun, sky, headlights, lit lamps, fog) and the background.
- fills.py: the OpenCV fills (ground layers, upright faces far to near, sun disc, rain).
- render.py: the frame renderer (Renderer), which runs the above per frame and camera.
- augment.py: the shifted camera of the augmented view and its label transform (CameraShift).
- topdown.py: the top-down debug view; contact.py: labelled contact sheets.
"""

from datagen.camera.augment import CameraShift, draw_shift
from datagen.camera.camera import FRONT_CAMERA, REAR_CAMERA, CameraPose, CameraSpec
from datagen.camera.contact import contact_sheet
from datagen.camera.render import Renderer, RenderStats
from datagen.camera.topdown import render_topdown
from datagen.camera.weather import WEATHERS, Weather

__all__ = [
    "FRONT_CAMERA",
    "REAR_CAMERA",
    "WEATHERS",
    "CameraPose",
    "CameraShift",
    "CameraSpec",
    "RenderStats",
    "Renderer",
    "Weather",
    "contact_sheet",
    "draw_shift",
    "render_topdown",
]
