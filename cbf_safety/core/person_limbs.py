"""A person's limbs as capsules between two tracked keypoints, from the tracker's point names.

Spheres at the keypoints leave the middle of a limb uncovered (a forearm 0.3 m long with
0.07-0.08 m spheres at the elbow and the hand leaves some 0.15 m of it bare). A limb is the
segment between two keypoints of one body plus a radius: the rows ``ObstacleSet.segments``
and ``ObstacleSet.segment_radii`` that
:class:`~cbf_safety.core.limb_barrier.LimbBarrier` keeps eq. (17) on.

Which points form a body: the tracker names a body tracker's points ``<input>/<index>``
(PoseArray: index = pose index) or ``<input>/<id>``, ``<input>/<ns>/<id>`` (MarkerArray:
id = body·100 + joint, :data:`~cbf_safety.core.obstacle_inputs.MARKER_BODY_STRIDE`), with
a status suffix (``#unconfirmed``, ``#conflict``) on points that are not confirmed. So a
point's body is (name prefix, id // 100) and its joint id % 100, the suffix dropped; a
limb (start joint, end joint, radius) gives one segment per body that reports both
joints. A joint reported twice (a confirmed point and its ``#conflict`` twin) gives a
segment for each pairing, so every plausible limb is kept clear of. A limb with an end
not reported (occluded: the tracker reports nothing for it) gives no segment; its visible
end keeps its sphere. A point whose last segment is not an integer (a TransformStamped
point, ``box``) belongs to no body.

Lengths in m.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from cbf_safety.core.capsule_barrier import segment_point_distance, segment_segment_distance
from cbf_safety.core.errors import ConfigError
from cbf_safety.core.obstacle_inputs import MARKER_BODY_STRIDE
from cbf_safety.core.obstacle_states import SUFFIX_SEPARATOR


@dataclass(frozen=True)
class Limb:
    """One limb of a body: the segment from one keypoint (joint) index to another.

    Attributes:
        start: joint index at one end (the pose index of a PoseArray, id % 100 of a
            MarkerArray), 0 to 99.
        end: joint index at the other end, not ``start``.
        radius_m: the limb's radius around the segment, m, in [0, 2] (the filter floors it
            at its ``obstacle_radius``).
    """

    start: int
    end: int
    radius_m: float

    def __post_init__(self) -> None:
        """Check the joint indices and the radius."""
        ends = []
        for value in (self.start, self.end):
            try:
                if isinstance(value, bool):
                    raise TypeError
                ends.append(operator.index(value))
            except TypeError as exc:
                raise ConfigError(f'limb ({self.start!r}, {self.end!r}): joint indices must '
                                  'be integers') from exc
        start, end = ends
        if not (0 <= start < MARKER_BODY_STRIDE and 0 <= end < MARKER_BODY_STRIDE):
            raise ConfigError(f'limb ({start}, {end}): joint indices must be in 0 to '
                              f'{MARKER_BODY_STRIDE - 1}')
        if start == end:
            raise ConfigError(f'limb ({start}, {end}): needs two different joints')
        radius = float(self.radius_m)
        if not 0.0 <= radius <= 2.0:  # NaN fails too
            raise ConfigError(f'limb ({start}, {end}): radius must be in [0, 2] m, got '
                              f'{self.radius_m!r}')
        object.__setattr__(self, 'start', start)
        object.__setattr__(self, 'end', end)
        object.__setattr__(self, 'radius_m', radius)


PERSON_LIMBS = (Limb(2, 4, 0.06), Limb(3, 5, 0.06), Limb(1, 2, 0.07), Limb(1, 3, 0.07))
"""The arms of :data:`~cbf_safety.core.obstacle_inputs.PERSON_KEYPOINTS` (head 0, torso 1,
left/right elbow 2/3, left/right hand 4/5): the forearms elbow–hand, 0.06 m (a forearm is
at most 0.10 m thick, half-width 0.05 m, and 1 cm of tracking error), and the upper arms
torso–elbow, 0.07 m (the elbow keypoint's sphere: an upper arm's half-width 0.05-0.06 m and
room). The torso keypoint is the chest's centre, so that segment runs through the shoulder:
the torso's 0.20 m sphere covers its inner end."""

_NO_SEGMENTS = np.zeros((0, 2), dtype=np.intp)
_NO_SEGMENTS.setflags(write=False)
_NO_RADII = np.zeros(0)
_NO_RADII.setflags(write=False)


def checked_limbs(limbs: Sequence[Limb | tuple[int, int, float]]) -> tuple[Limb, ...]:
    """Return the limbs as :class:`Limb` (tuples (start, end, radius_m) converted).

    Raises:
        ConfigError: a limb is not a Limb or a 3-tuple, or is invalid.
    """
    checked = []
    for limb in limbs:
        if isinstance(limb, Limb):
            checked.append(limb)
            continue
        try:
            start, end, radius = limb
        except (TypeError, ValueError) as exc:
            raise ConfigError(f'a limb is (start joint, end joint, radius_m), got '
                              f'{limb!r}') from exc
        checked.append(Limb(start, end, radius))
    return tuple(checked)


def keypoint_of(name: str) -> tuple[tuple[str, int], int] | None:
    """Return a point name's body (name prefix, id // 100) and joint (id % 100), or None.

    ``poses/4`` → (('poses', 0), 4); ``body/k4a/105#conflict`` → (('body/k4a', 1), 5);
    ``box`` (no integer after a slash) → None.
    """
    base = name.split(SUFFIX_SEPARATOR, 1)[0]
    prefix, slash, index = base.rpartition('/')
    if not slash or not index.isdigit():
        return None
    number = int(index)
    return (prefix, number // MARKER_BODY_STRIDE), number % MARKER_BODY_STRIDE


def limb_segments(names: Sequence[str], limbs: Sequence[Limb]
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Return the limbs' segments (M, 2) (indices into ``names``) and radii (M,), m.

    Bodies in the order their first point appears in ``names``, then the limbs in the
    order given; a limb with an end the body does not report gives no segment (see the
    module docstring). Both arrays are read-only; (0, 2) and (0,) without a segment.
    """
    if not limbs:
        return _NO_SEGMENTS, _NO_RADII
    bodies: dict[tuple[str, int], dict[int, list[int]]] = {}
    for k, name in enumerate(names):
        keypoint = keypoint_of(name)
        if keypoint is not None:
            body, joint = keypoint
            bodies.setdefault(body, {}).setdefault(joint, []).append(k)
    pairs: list[tuple[int, int]] = []
    radii: list[float] = []
    for joints in bodies.values():
        for limb in limbs:
            for i in joints.get(limb.start, ()):
                for j in joints.get(limb.end, ()):
                    pairs.append((i, j))
                    radii.append(limb.radius_m)
    if not pairs:
        return _NO_SEGMENTS, _NO_RADII
    segments = np.array(pairs, dtype=np.intp)
    radius = np.array(radii, dtype=float)
    segments.setflags(write=False)
    radius.setflags(write=False)
    return segments, radius


def arm_limb_distances(points: np.ndarray, radii: np.ndarray, capsule_ends: np.ndarray,
                       capsule_radii: np.ndarray, keypoints: np.ndarray, segments: np.ndarray,
                       segment_radii: np.ndarray) -> np.ndarray:
    """Return the surface distance (..., E, M) of each arm element to each limb, m.

    The report's measure of eq. (17)'s d without the filter's margin: the elements are the
    k control-point spheres (``points`` (..., k, 3) m, ``radii`` (k,) m) then the L link
    capsules (``capsule_ends`` (L, 2) indices into the points, ``capsule_radii`` (L,) m);
    the limbs the M ``segments`` ((M, 2) indices into ``keypoints`` (..., N, 3) m) with
    ``segment_radii`` (M,) m (floor them at the obstacle radius before). A limb with an
    absent (NaN) end is +inf away.
    """
    present = np.isfinite(keypoints[..., 0])
    somewhere = np.where(present[..., None], keypoints, 0.0)
    a = somewhere[..., segments[:, 0], :][..., None, :, :]            # (..., 1, M, 3)
    b = somewhere[..., segments[:, 1], :][..., None, :, :]
    rho = segment_point_distance(a, b, points[..., :, None, :]).distance  # (..., k, M)
    distance = rho - radii[:, None]
    if capsule_ends.size:
        rho = segment_segment_distance(points[..., capsule_ends[:, 0], None, :],
                                       points[..., capsule_ends[:, 1], None, :], a, b).distance
        distance = np.concatenate([distance, rho - capsule_radii[:, None]], axis=-2)
    distance -= segment_radii
    seen = present[..., segments[:, 0]] & present[..., segments[:, 1]]  # (..., M)
    return np.where(seen[..., None, :], distance, np.inf)
