"""Camera schemas: intrinsics at a stated size, camera height, mounting."""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import BaseModel, Field, ValidationError, model_validator

from gfm_service.schemas.common import MAX_DIM, FiniteFloat, Strict
from models.camera import PinholeCamera, mounting_normal
from models.static_mask import MAX_POLYGONS, MAX_VERTICES, StaticMask

__all__ = ["Intrinsics", "Mounting", "CameraCreate", "CameraPublic", "CAMERA_ID_PATTERN", "LIMITS", "CameraInputError",
           "inline_camera", "check_image_size", "check_mounting"]

CAMERA_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
"""Camera ids become parts of log lines and file names: no separators, no '%', <= 64 chars.
Matched with ``re.fullmatch`` (``$`` alone would let a trailing newline through)."""

LIMITS = {
    "focal_px": (0.0, 1e6),  # exclusive low: fx, fy > 0
    "camera_height_m": (0.05, 100.0),
    "gamma": (-100.0, 100.0),
    "normal_component": (-1e3, 1e3),
}
"""Physical ranges of the numbers a camera carries. The ranges themselves fit float32, but a
value inside one can still not survive it (a focal length of 1e-300 px is > 0 and becomes 0):
every number is a :data:`~gfm_service.schemas.common.FiniteFloat`, checked in float32 too."""

Focal = Annotated[FiniteFloat, Field(gt=LIMITS["focal_px"][0], le=LIMITS["focal_px"][1],
                                     description="pixels, (0, 1e6]")]
CameraHeight = Annotated[FiniteFloat, Field(ge=LIMITS["camera_height_m"][0], le=LIMITS["camera_height_m"][1],
                                            description="metres above the road plane, [0.05, 100]")]
GammaBound = Annotated[FiniteFloat, Field(ge=LIMITS["gamma"][0], le=LIMITS["gamma"][1])]
NormalComponent = Annotated[FiniteFloat, Field(ge=LIMITS["normal_component"][0], le=LIMITS["normal_component"][1])]
Fraction = Annotated[FiniteFloat, Field(ge=0.0, le=1.0)]
Vertex = Annotated[list[Fraction], Field(min_length=2, max_length=2, description="[x, y], fractions of the width and height")]
Polygon = Annotated[list[Vertex], Field(min_length=3, max_length=MAX_VERTICES)]
StaticMaskPolygons = Annotated[list[Polygon], Field(
    min_length=1, max_length=MAX_POLYGONS,
    description="where the camera sees no scene (its bonnet, a logo): polygons of [x, y] vertices as fractions of "
                "the image, (0, 0) top left; left out of pose estimation, the adaptation losses and the gate")]


class Intrinsics(Strict):
    """Pinhole intrinsics in pixels of an image of ``width`` x ``height``.

    Convention: pixel centres at integer coordinates, ``u`` along the width (OpenCV).
    Bounds: ``0 < fx, fy <= 1e6``; the principal point within one image size of the image
    (``-width <= cx <= 2 width``, the same for ``cy``).
    """

    fx: Focal
    fy: Focal
    cx: FiniteFloat = Field(ge=-2 * MAX_DIM, le=2 * MAX_DIM)
    cy: FiniteFloat = Field(ge=-2 * MAX_DIM, le=2 * MAX_DIM)
    width: int = Field(gt=0, le=MAX_DIM)
    height: int = Field(gt=0, le=MAX_DIM)

    @model_validator(mode="after")
    def _principal_point_near_the_image(self) -> "Intrinsics":
        if not -self.width <= self.cx <= 2 * self.width:
            raise ValueError(f"cx: {self.cx} is more than one image width ({self.width}) outside the image")
        if not -self.height <= self.cy <= 2 * self.height:
            raise ValueError(f"cy: {self.cy} is more than one image height ({self.height}) outside the image")
        return self

    def matrix(self) -> list[list[float]]:
        return [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]]

    def camera(self, camera_height: float) -> PinholeCamera:
        """The library's form of this camera (the one conversion at the API edge)."""
        return PinholeCamera.from_matrix(self.matrix(), self.width, self.height, camera_height)

    @classmethod
    def from_camera(cls, camera: PinholeCamera) -> "Intrinsics":
        """The intrinsics a prediction used (e.g. resampled to the model's input size)."""
        K = camera.K
        # derived, not input: resampling may carry fx past the input bound, so no re-validation
        return cls.model_construct(fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]), cy=float(K[1, 2]),
                                   width=camera.width, height=camera.height)


class Mounting(Strict):
    """How the camera sits on the vehicle: pitch/roll in degrees, or a reference normal.

    Convention (that of :func:`models.camera.mounting_normal`): ``pitch_deg > 0`` tilts
    the optical axis down towards the road; ``roll_deg > 0`` tips the camera's x axis (image
    right) down, i.e. turns it clockwise as seen from behind. The implied road normal in the
    camera frame (up, away from the road) is ``n = [-sin(r) cos(p), -cos(r) cos(p), -sin(p)]``;
    a level camera has ``[0, -1, 0]``.
    """

    pitch_deg: FiniteFloat | None = Field(None, ge=-45, le=45)
    roll_deg: FiniteFloat | None = Field(None, ge=-45, le=45)
    normal: list[NormalComponent] | None = Field(None, min_length=3, max_length=3)

    @model_validator(mode="after")
    def _one_form(self) -> "Mounting":
        if self.normal is not None:
            if self.pitch_deg is not None or self.roll_deg is not None:
                raise ValueError("give either pitch_deg/roll_deg or normal, not both")
            norm = math.sqrt(sum(v * v for v in self.normal))
            if norm < 1e-6:
                raise ValueError("normal must be non-zero")
            if self.normal[1] / norm > -0.5:
                raise ValueError("normal must point up (negative y in the camera frame) within 60 deg")
        return self

    def reference_normal(self) -> list[float]:
        """Unit road normal in the camera frame implied by this mounting."""
        if self.normal is not None:
            norm = math.sqrt(sum(v * v for v in self.normal))
            return [v / norm for v in self.normal]
        # the library's one formula: `gfm adapt` gets the same bits for a clip
        return [float(v) for v in mounting_normal(self.pitch_deg or 0.0, self.roll_deg or 0.0)]


class CameraInputError(ValueError):
    """Intrinsics, a camera height or a mounting that the API refuses (422 with ``code``) and
    ``gfm`` refuses with the same message (exit 2): the one check both call."""

    def __init__(self, message: str, code: str) -> None:
        super().__init__(message)
        self.message = message
        self.code = code


def _pydantic_message(err: ValidationError) -> str:
    return "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in err.errors())


def inline_camera(fx: float, fy: float, cx: float, cy: float, width: int, height: int,
                  camera_height: float) -> tuple[Intrinsics, float]:
    """Intrinsics stated for a ``width`` x ``height`` image and a camera height, checked as
    ``POST /v1/infer`` checks its inline camera (and ``gfm predict`` / ``gfm adapt`` theirs).

    Raises:
        CameraInputError: ``invalid_intrinsics`` (the bounds of :class:`Intrinsics`: focal
            lengths in (0, 1e6], principal point within one image size of the image) or
            ``invalid_camera_height`` (outside ``LIMITS["camera_height_m"]``).

    Example:
        >>> inline_camera(74.4, 74.4, 62.8, 29.3, 128, 64, 1.65)[1]
        1.65
        >>> inline_camera(74.4, 74.4, 62.8, 29.3, 128, 64, 0.01)
        Traceback (most recent call last):
        ...
        gfm_service.schemas.cameras.CameraInputError: camera_height: must be a number of metres in [0.05, 100.0], got 0.01
    """
    try:
        intr = Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy, width=width, height=height)
    except ValidationError as e:
        raise CameraInputError(f"intrinsics: {_pydantic_message(e)}", "invalid_intrinsics") from None
    lo, hi = LIMITS["camera_height_m"]
    if not (lo <= camera_height <= hi):
        raise CameraInputError(f"camera_height: must be a number of metres in [{lo}, {hi}], got {camera_height}",
                               "invalid_camera_height")
    return intr, float(camera_height)


def check_image_size(intr: Intrinsics, width: int, height: int) -> None:
    """Intrinsics must be stated for the image they are used with (no silent rescaling).

    Raises:
        CameraInputError: ``intrinsics_size_mismatch``.
    """
    if (intr.width, intr.height) != (width, height):
        raise CameraInputError(f"intrinsics: stated for {intr.width}x{intr.height} but the image is {width}x{height}",
                               "intrinsics_size_mismatch")


def check_mounting(pitch_deg: float | None, roll_deg: float | None) -> Mounting:
    """A pitch/roll mounting within the bounds of :class:`Mounting` (the camera API's).

    Raises:
        CameraInputError: ``invalid_mounting``.
    """
    try:
        return Mounting(pitch_deg=pitch_deg, roll_deg=roll_deg)
    except ValidationError as e:
        raise CameraInputError(f"mounting: {_pydantic_message(e)}", "invalid_mounting") from None


class CameraCreate(Strict):
    """Body of ``PUT /v1/cameras/{camera_id}`` (creates or replaces the camera)."""

    intrinsics: Intrinsics
    camera_height: CameraHeight
    mounting: Mounting = Field(default_factory=Mounting)
    gamma_min: GammaBound | None = Field(None, description="output gamma range of versions adapted for this camera")
    gamma_max: GammaBound | None = None
    online_adaptation_every: int = Field(
        0, ge=0, le=1_000_000, description="start a stream adaptation job every N new frames (0: off)"
    )
    static_mask: StaticMaskPolygons | None = None

    def static_mask_region(self) -> StaticMask | None:
        """The library's form of ``static_mask`` (None without one), built from the field as it is
        now (about 20 us for a bonnet: its coverage raster is cached)."""
        return None if self.static_mask is None else StaticMask.from_lists(self.static_mask)

    @model_validator(mode="after")
    def _static_mask(self) -> "CameraCreate":
        self.static_mask_region()  # the library's rules (GeometryInputError is a ValueError: a 422)
        return self

    @model_validator(mode="after")
    def _range(self) -> "CameraCreate":
        if (self.gamma_min is None) != (self.gamma_max is None):
            raise ValueError("give both gamma_min and gamma_max or neither")
        if self.gamma_min is not None and self.gamma_max is not None and self.gamma_min >= self.gamma_max:
            raise ValueError("gamma_min must be < gamma_max")
        return self


class OnlineStatus(BaseModel):
    """Online adaptation as in force now (``gfm_service.services.online``)."""

    every: int = Field(description="configured interval, new frames (0: off)")
    effective_every: int = Field(description="interval after back-off: every x 2^min(rejections, 5)")
    consecutive_rejections: int = Field(description="stream jobs rejected or failed since the last accepted one")
    frames_since_snapshot: int
    backed_off: bool


class CameraPublic(BaseModel):
    id: str
    intrinsics: Intrinsics
    camera_height: float
    mounting: Mounting
    normal_ref: list[float]
    gamma_min: float | None
    gamma_max: float | None
    online_adaptation_every: int
    static_mask: list[list[list[float]]] | None = None
    online: OnlineStatus
    production_version: int | None
    created: float
    updated: float
