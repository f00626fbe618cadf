"""The BEV grid: cells, metres, and named regions (crops).

Convention
----------
A grid of ``size x size`` cells, ``resolution_m`` metres per cell, origin ``(o_x, o_y)`` in
cells (default ``(size/2, size/2)``). Cell centres are at integer (u, v). Two axis conventions:

- ``paper`` (the default, DESIGN's formula): cell (column ``u``, row ``v``) is the ground point of
  ego frame i ``p = [(o_y - v) r, (u - o_x) r, 0]``: up the image (smaller ``v``) is forward
  (+x), right (larger ``u``) is +y, the robot's *left*, so the grid drawn as an image is the
  ground seen from *below*.
- ``top-view``: ``p = [(o_y - v) r, (o_x - u) r, 0]``: right is the robot's right, the ground as
  seen from above (for models whose BEV features are laid out that way).

``sign`` is +1 for ``paper`` and -1 for ``top-view``: ``p_y = sign (u - o_x) r`` and
``u' = o_x + sign p'_y / r``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from ..errors import ProfileError


@dataclass(frozen=True, slots=True)
class Region:
    """A crop of the grid: columns ``u0 .. u0+width``, rows ``v0 .. v0+height``."""

    name: str
    u0: int
    v0: int
    width: int
    height: int

    @property
    def slices(self) -> tuple[slice, slice]:
        """``(rows, cols)`` slices into a ``(..., H, W)`` array."""
        return slice(self.v0, self.v0 + self.height), slice(self.u0, self.u0 + self.width)


def _full(size: int) -> Region:
    return Region("full", 0, 0, size, size)


def _front(size: int) -> Region:
    # forward half (rows above the origin: x > 0), centre half of the width
    return Region("front", size // 4, 0, size // 2, size // 2)


def _rear(size: int) -> Region:
    return Region("rear", size // 4, size // 2, size // 2, size // 2)


REGIONS = {"full": _full, "front": _front, "rear": _rear}
CONVENTIONS = ("paper", "top-view")


@dataclass(frozen=True, slots=True)
class BevGrid:
    """``size`` cells square, ``resolution_m`` metres per cell, origin in cells (default centre)."""

    size: int = 128
    resolution_m: float = 0.8
    origin: tuple[float, float] | None = None
    convention: str = "paper"  # paper | top-view (see the module text)

    def __post_init__(self) -> None:
        if (
            not isinstance(self.size, int)
            or self.size < 2
            or not self.resolution_m > 0
            or self.resolution_m == float("inf")
        ):
            raise ProfileError(
                f"BEV grid needs size >= 2 and resolution_m > 0, got {self.size}, {self.resolution_m}"
            )
        if self.convention not in CONVENTIONS:
            raise ProfileError(
                f"unknown BEV convention {self.convention!r}", hint=f"use one of {CONVENTIONS}"
            )
        if self.origin is None:
            object.__setattr__(self, "origin", (self.size / 2.0, self.size / 2.0))
        else:
            object.__setattr__(self, "origin", (float(self.origin[0]), float(self.origin[1])))

    @property
    def o_x(self) -> float:
        return self.origin[0]  # type: ignore[index]

    @property
    def o_y(self) -> float:
        return self.origin[1]  # type: ignore[index]

    @property
    def sign(self) -> float:
        """+1 for ``paper``, -1 for ``top-view``: ``p_y = sign (u - o_x) r``."""
        return 1.0 if self.convention == "paper" else -1.0

    @property
    def extent_m(self) -> float:
        return self.size * self.resolution_m

    def resized(self, size: int) -> BevGrid:
        """The same metric extent with ``size`` cells (metres per cell change accordingly); the
        origin scales with it, so every ground point keeps its place relative to the grid (a
        centred grid stays centred, an ego at the bottom edge stays there)."""
        k = size / self.size
        return replace(
            self, size=size, resolution_m=self.extent_m / size, origin=(self.o_x * k, self.o_y * k)
        )

    def region(self, name: str | Region) -> Region:
        if isinstance(name, Region):
            return name
        if name not in REGIONS:
            raise ProfileError(f"unknown BEV region {name!r}", hint=f"regions: {sorted(REGIONS)}")
        return REGIONS[name](self.size)

    def to_dict(self) -> dict:
        return {
            "size": self.size,
            "resolution_m": self.resolution_m,
            "origin": [self.o_x, self.o_y],
            "convention": self.convention,
        }
