"""Per-viewpoint annotation records of a LUDO dataset and their on-disk formats.

``ViewAnnotation`` is what the synthetic generator knows as ground truth and what the reader
returns for one target seen from one viewpoint; the round trip generator -> files -> reader must
preserve every field.
"""
from __future__ import annotations

from dataclasses import dataclass

from ludo_sim.layout import EnvId

# Bounding box the dataset uses for a fully occluded target: "target not localisable".
FULLY_OCCLUDED_BOX: tuple[int, int, int, int] = (99, 99, 201, 201)
OCCLUSION_LEVELS: tuple[str, ...] = ('none', 'partial', 'full')


@dataclass(frozen=True)
class ViewAnnotation:
    env: EnvId                      # multi-target environment (trial)
    target_id: int                  # index of the target within its trial, 0-based
    class_key: str                  # ludo_msgs_py.classes key
    rel_x: float                    # viewpoint coordinates as written in the file name
    rel_y: float
    rel_z: float
    image_width: int                # slice size in pixels
    image_height: int
    bbox: tuple[int, int, int, int]  # xmin, ymin, xmax, ymax in slice pixels (FULLY_OCCLUDED_BOX if full)
    occlusion: str                  # one of OCCLUSION_LEVELS
    visible_fraction: float         # share of the target's silhouette that is visible, 0..1
    uav_lat: float                  # WGS-84 degrees
    uav_lon: float
    uav_alt: float                  # metres above take-off (ground)
    camera_azimuth: float           # degrees clockwise from north, [0, 360)
    camera_pitch: float             # degrees, -90 = straight down
    target_lat: float
    target_lon: float
    target_orientation: float       # vehicle heading, degrees clockwise from north
    slice_path: str                 # relative to the dataset root
    mask_path: str | None = None    # semantic mask beside the slice, relative to the root

    @property
    def localisable(self) -> bool:
        return self.occlusion != 'full'
