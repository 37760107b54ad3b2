"""Where the poses of a run come from: one enum for the library, the CLI (``--poses``) and the
API (``"poses"``), in a module of its own so the API's schemas and the HTTP client import it
without the triplet source's OpenCV and pose estimation."""

from __future__ import annotations

import enum

__all__ = ["PoseMode"]


class PoseMode(str, enum.Enum):
    """Where the relative poses of the triplets come from: the clips' own (``given``),
    two-view geometry scaled by the road and the camera height (``estimated``), a PoseNet
    anchored to the estimated poses (``learned``); ``auto``: given when every clip has poses,
    else estimated. The one enum of the library, the CLI (``--poses``) and the API (``poses``)."""

    given = "given"
    estimated = "estimated"
    learned = "learned"
    auto = "auto"

    def resolve(self, every_clip_has_poses: bool) -> PoseMode:
        """The mode a run uses: ``auto`` decided by the clips, any other mode itself."""
        if self is not PoseMode.auto:
            return self
        return PoseMode.given if every_clip_has_poses else PoseMode.estimated
