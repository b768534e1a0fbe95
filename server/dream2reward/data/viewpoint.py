"""Where a Meta-World camera stands: a viewpoint is part of a dataset's recipe.

A `Viewpoint` is either one of Meta-World's named cameras (`corner`, the one every dataset
before viewpoints used, `corner2`, `corner3`, `corner4`, `topview`, and the wrist cameras
`behindGripper`, `gripperPOV` that move with the hand) or an **orbit** camera: it stands
`distance` metres from the point `lookat` (world x, y, z; the table's workspace is around
(0, 0.65, 0.1)), at `azimuth` degrees around the vertical axis (0 = on +x, the robot's right;
90 = on +y, facing the robot across the table; 270 = behind the robot) and `elevation` degrees
above the horizontal, looking at `lookat`, with a vertical field of view of `fovy` degrees.

A `ViewSpec` says how a dataset chooses its viewpoints: a named camera, one orbit pose
(`orbit:AZ,EL,DIST`), or a named distribution of orbit poses (`ORBITS`) from which one pose is
drawn per episode (task, seed and protocol; fixed within the episode). The dataset records each
episode's exact pose (`viewpoint`) and the spec it came from (`viewpoint_kind`).
"""

from __future__ import annotations

import math
import re
import zlib
from dataclasses import dataclass

import numpy as np

from dream2reward.foundations.errors import D2RError

WORLD_CAMERAS = ("corner", "corner2", "corner3", "corner4", "topview")
WRIST_CAMERAS = ("behindGripper", "gripperPOV")
NAMED = WORLD_CAMERAS + WRIST_CAMERAS
LOOKAT = (0.0, 0.65, 0.1)  # the table's workspace, world metres


@dataclass(frozen=True)
class Viewpoint:
    """A named camera (`name`), or an orbit pose when `name` is None (see module docstring)."""

    name: str | None = "corner"
    azimuth: float = 225.0
    elevation: float = 20.0
    distance: float = 1.8
    lookat: tuple[float, float, float] = LOOKAT
    fovy: float = 45.0

    def __post_init__(self) -> None:
        if self.name is not None and self.name not in NAMED:
            raise D2RError(f"camera {self.name!r}: choose one of {list(NAMED)} or orbit:AZ,EL,DIST")
        if self.name is None and not (0.3 <= self.distance <= 5 and -89 <= self.elevation <= 89):
            raise D2RError("orbit camera: distance must be in [0.3, 5] m, elevation in [-89, 89]")
        if not 10 <= self.fovy <= 120:
            raise D2RError("orbit camera: fovy must be in [10, 120] degrees")

    def __str__(self) -> str:
        if self.name is not None:
            return self.name
        look = "/".join(f"{v:.3f}" for v in self.lookat)
        return (
            f"orbit:{self.azimuth:.1f},{self.elevation:.1f},{self.distance:.3f}"
            f",look={look},fovy={self.fovy:.1f}"
        )

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World position and MuJoCo quaternion (w, x, y, z) of the orbit camera. MuJoCo's
        camera looks along its frame's -z; like Meta-World's own cameras its +y points down
        the image, so the offscreen frame (rows bottom-up) comes out upright once flipped."""
        az, el = math.radians(self.azimuth), math.radians(self.elevation)
        back = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        pos = np.asarray(self.lookat, float) + self.distance * back
        z = back  # the camera looks along -z, i.e. towards lookat
        right = np.cross([0.0, 0.0, 1.0], z)
        right /= np.linalg.norm(right)
        up = np.cross(z, right)
        return pos, _quat(np.stack([-right, -up, z], axis=1))


@dataclass(frozen=True)
class Orbit:
    """A distribution of orbit poses: each range is drawn uniformly."""

    azimuth: tuple[float, float] = (0.0, 360.0)
    elevation: tuple[float, float] = (20.0, 55.0)
    distance: tuple[float, float] = (1.3, 2.0)
    lookat_jitter: float = 0.08  # metres, per axis
    fovy: tuple[float, float] = (40.0, 55.0)

    def draw(self, rng: np.random.Generator) -> Viewpoint:
        u = lambda r: float(rng.uniform(*r))  # noqa: E731
        az, el, d, fovy = u(self.azimuth), u(self.elevation), u(self.distance), u(self.fovy)
        jitter = rng.uniform(-self.lookat_jitter, self.lookat_jitter, 3)
        look = tuple(float(round(v, 3)) for v in np.asarray(LOOKAT) + jitter)
        return Viewpoint(None, round(az % 360, 1), round(el, 1), round(d, 3), look, round(fovy, 1))


# Named distributions. `orbit` is what viewpoint-robust models train on; the others lie outside
# its ranges (farther, higher, lower) and are for evaluation on placements never trained on.
ORBITS: dict[str, Orbit] = {
    "orbit": Orbit(),
    "orbit-far": Orbit(distance=(2.2, 2.6)),
    "orbit-high": Orbit(elevation=(60.0, 72.0)),
    "orbit-low": Orbit(elevation=(8.0, 16.0)),
}


@dataclass(frozen=True)
class ViewSpec:
    """How one dataset entry chooses viewpoints: a fixed one, or an `ORBITS` distribution."""

    kind: str  # the name recorded as `viewpoint_kind`
    fixed: Viewpoint | None = None

    @classmethod
    def parse(cls, text: str) -> ViewSpec:
        """`corner2`, `orbit` (a distribution of `ORBITS`) or `orbit:AZ,EL,DIST`."""
        t = text.strip()
        if t in ORBITS:
            return cls(t)
        if t in NAMED:
            return cls(t, Viewpoint(t))
        m = re.fullmatch(r"orbit:([-\d.]+),([-\d.]+),([\d.]+)", t)
        if m:
            v = Viewpoint(None, float(m[1]) % 360, float(m[2]), float(m[3]))
            return cls(str(v), v)
        raise D2RError(
            f"viewpoint {text!r}: expected a camera name ({', '.join(NAMED)}), a distribution "
            f"({', '.join(ORBITS)}) or orbit:AZIMUTH,ELEVATION,DISTANCE (degrees, metres)"
        )

    def choose(self, task: str, seed: int, protocol: str) -> Viewpoint:
        if self.fixed is not None:
            return self.fixed
        rng = np.random.default_rng([seed, zlib.crc32(f"{task}/{protocol}/{self.kind}".encode())])
        return ORBITS[self.kind].draw(rng)

    def __str__(self) -> str:
        return self.kind


def _quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrix (columns: the frame's axes in world coordinates) -> (w, x, y, z)."""
    w = math.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1 + r[0, 0] - r[1, 1] - r[2, 2])) / 2, r[2, 1] - r[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1 - r[0, 0] + r[1, 1] - r[2, 2])) / 2, r[0, 2] - r[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1 - r[0, 0] - r[1, 1] + r[2, 2])) / 2, r[1, 0] - r[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


def recorded_kind(extra: dict, source: str | None) -> str:
    """The viewpoint kind of a dataset record: its recipe's `viewpoint_kind`; Meta-World datasets
    made before viewpoints were recorded were all rendered from `corner`; others are `dataset`."""
    if "viewpoint_kind" in extra:
        return str(extra["viewpoint_kind"])
    return "corner" if (source or "").startswith("metaworld/") else "dataset"


def trained_viewpoints(meta: dict) -> list[str]:
    """The viewpoint kinds a checkpoint's field was trained on (its meta's `viewpoints`; a
    checkpoint from before the record was trained on Meta-World's `corner` camera alone)."""
    return list(meta.get("viewpoints", ["corner"]))
