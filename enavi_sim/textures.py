"""Procedural, seeded surface textures with mip pyramids, packed for the numba renderer.

Every texture is a square of ``TEXTURE_SIZE`` texels holding linear reflectance (albedo) in four
channels: red, green, blue and the luminance ``Y = 0.2126 R + 0.7152 G + 0.0722 B`` that the event
sensor sees. Textures repeat; each one carries its physical size (metres per repeat), so walls,
floors and clothing keep a fixed texel density in the world.

The renderer samples a texture bilinearly on the mip level whose texel footprint matches the
pixel's, so distant floors do not alias into flickering pixels (which the event sensor would turn
into spurious events). All textures of a scene are packed into one flat ``float32`` array
(:class:`TextureAtlas`) with an offset table, the form numba kernels take.

Textures depend only on their name and parameters (each has its own seed derived from its name),
never on the episode seed: a map looks the same in every episode.
"""

from __future__ import annotations

import dataclasses
import functools
import zlib
from collections.abc import Callable, Sequence

import cv2
import numpy as np
import numpy.typing as npt

__all__ = [
    "LUMA_WEIGHTS",
    "MIP_LEVELS",
    "TEXTURE_SIZE",
    "Texture",
    "TextureAtlas",
    "build_atlas",
    "make_texture",
    "texture_names",
]

TEXTURE_SIZE = 256
"""Texels per side of every texture (a power of two: the renderer wraps with a bit mask)."""
MIP_LEVELS = 9
"""256, 128, ..., 1 texels per side."""
LUMA_WEIGHTS = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
"""Rec. 709 luminance of linear RGB: what a monochrome event pixel integrates."""

FloatImage = npt.NDArray[np.float32]


@dataclasses.dataclass(frozen=True)
class Texture:
    """One repeating surface texture.

    Attributes:
        name: the texture's name (also its seed).
        albedo: (S, S, 3) float32 linear reflectance in [0, 1].
        size_m: world size of one repeat, metres (both directions).
    """

    name: str
    albedo: FloatImage
    size_m: float


def _rng(name: str) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32(name.encode()))


def _smooth_noise(rng: np.random.Generator, scale_px: float, size: int = TEXTURE_SIZE) -> FloatImage:
    """Tileable smooth noise in [-1, 1]: white noise blurred with wrap-around borders."""
    noise = rng.standard_normal((size, size)).astype(np.float32)
    tiled = np.tile(noise, (3, 3))
    sigma = max(scale_px, 0.5)
    blurred = cv2.GaussianBlur(tiled, (0, 0), sigmaX=sigma, sigmaY=sigma)[size : 2 * size, size : 2 * size]
    blurred -= blurred.mean()
    peak = float(np.abs(blurred).max()) or 1.0
    return (blurred / peak).astype(np.float32)


def _colour(rgb: Sequence[float], size: int = TEXTURE_SIZE) -> FloatImage:
    return np.broadcast_to(np.asarray(rgb, dtype=np.float32), (size, size, 3)).copy()


def _modulate(base: FloatImage, field: FloatImage, amount: float) -> FloatImage:
    return np.clip(base * (1.0 + amount * field[..., None]), 0.0, 1.0).astype(np.float32)


def _plaster(rgb: Sequence[float], seed: str) -> FloatImage:
    rng = _rng(seed)
    field = 0.6 * _smooth_noise(rng, 18.0) + 0.4 * _smooth_noise(rng, 3.0)
    return _modulate(_colour(rgb), field, 0.12)


def _bricks(seed: str) -> FloatImage:
    rng = _rng(seed)
    size = TEXTURE_SIZE
    rows, cols = 8, 4
    brick_h, brick_w = size // rows, size // cols
    image = np.empty((size, size, 3), np.float32)
    for row in range(rows):
        offset = (brick_w // 2) * (row % 2)
        for col in range(cols + 1):
            tint = rng.uniform(0.8, 1.15)
            colour = np.array([0.55, 0.27, 0.18], np.float32) * tint
            x0 = col * brick_w - offset
            xs = np.arange(x0, x0 + brick_w) % size
            image[row * brick_h : (row + 1) * brick_h][:, xs] = colour
    mortar = np.zeros((size, size), bool)
    mortar[:: size // rows, :] = True
    mortar[1 :: size // rows, :] = True
    for row in range(rows):
        offset = (brick_w // 2) * (row % 2)
        for col in range(cols + 1):
            x = (col * brick_w - offset) % size
            mortar[row * brick_h : (row + 1) * brick_h, x] = True
            mortar[row * brick_h : (row + 1) * brick_h, (x + 1) % size] = True
    image[mortar] = (0.62, 0.6, 0.56)
    return _modulate(image, _smooth_noise(rng, 2.0), 0.15)


def _panels(rgb: Sequence[float], seed: str, planks: int, vertical: bool) -> FloatImage:
    """Wood-like planks: per-plank tint, grain along the plank, a dark seam between planks."""
    rng = _rng(seed)
    size = TEXTURE_SIZE
    plank = size // planks
    image = _colour(rgb)
    grain = _smooth_noise(rng, 1.5)
    grain = cv2.GaussianBlur(grain, (0, 0), sigmaX=12.0, sigmaY=0.8) if vertical else grain
    for k in range(planks):
        tint = rng.uniform(0.82, 1.15)
        image[:, k * plank : (k + 1) * plank] *= tint
        image[:, k * plank : k * plank + 2] *= 0.55
    image = _modulate(image, grain / max(float(np.abs(grain).max()), 1e-6), 0.18)
    if not vertical:
        image = np.ascontiguousarray(np.transpose(image, (1, 0, 2)))
    return image


def _tiles(rgb_a: Sequence[float], rgb_b: Sequence[float], seed: str, tiles: int) -> FloatImage:
    rng = _rng(seed)
    size = TEXTURE_SIZE
    tile = size // tiles
    yy, xx = np.mgrid[0:size, 0:size]
    checker = ((yy // tile + xx // tile) % 2).astype(bool)
    image = np.where(checker[..., None], _colour(rgb_a), _colour(rgb_b)).astype(np.float32)
    grout = (yy % tile < 2) | (xx % tile < 2)
    image[grout] *= 0.7
    return _modulate(image, _smooth_noise(rng, 4.0), 0.08)


def _carpet(rgb: Sequence[float], seed: str) -> FloatImage:
    rng = _rng(seed)
    field = 0.5 * _smooth_noise(rng, 1.0) + 0.5 * _smooth_noise(rng, 10.0)
    return _modulate(_colour(rgb), field, 0.25)


def _posters(base: Sequence[float], seed: str) -> FloatImage:
    """Painted wall with framed posters and a skirting board: strong edges at known heights."""
    rng = _rng(seed)
    size = TEXTURE_SIZE
    image = _plaster(base, seed + "/plaster")
    for _ in range(3):
        width, height = rng.integers(40, 90), rng.integers(50, 100)
        x0 = int(rng.integers(0, size - width))
        y0 = int(rng.integers(60, 150))
        colour = rng.uniform(0.08, 0.85, size=3).astype(np.float32)
        image[y0 : y0 + height, x0 : x0 + width] = 0.15
        inner = image[y0 + 3 : y0 + height - 3, x0 + 3 : x0 + width - 3]
        stripes = (np.arange(inner.shape[0])[:, None] // rng.integers(6, 20)) % 2
        inner[...] = np.where(stripes[..., None] == 1, colour, colour * 0.55)
    image[size - 14 :, :] = (0.25, 0.22, 0.2)  # skirting board, at the bottom of the wall
    return image


def _fabric(rgb: Sequence[float], seed: str, stripe_px: int = 0, stripe_gain: float = 1.0) -> FloatImage:
    """Clothing: a fine weave, optional horizontal stripes (stripe_px texels each)."""
    rng = _rng(seed)
    image = _modulate(_colour(rgb), _smooth_noise(rng, 0.8), 0.1)
    if stripe_px > 0:
        stripes = (np.arange(TEXTURE_SIZE) // stripe_px) % 2 == 1
        image[stripes] = np.clip(image[stripes] * stripe_gain, 0.0, 1.0)
    return image


def _board() -> FloatImage:
    """Uniform white: the calibration board's lit squares are drawn by the renderer."""
    return _colour((0.9, 0.9, 0.9))


_TEXTURES: dict[str, tuple[Callable[[], FloatImage], float]] = {
    # name: (generator, metres per repeat)
    "plaster_white": (lambda: _plaster((0.78, 0.76, 0.72), "plaster_white"), 1.5),
    "plaster_green": (lambda: _plaster((0.45, 0.58, 0.46), "plaster_green"), 1.5),
    "plaster_blue": (lambda: _plaster((0.42, 0.5, 0.66), "plaster_blue"), 1.5),
    "posters_white": (lambda: _posters((0.8, 0.78, 0.74), "posters_white"), 2.7),
    "posters_yellow": (lambda: _posters((0.78, 0.7, 0.45), "posters_yellow"), 2.7),
    "bricks": (lambda: _bricks("bricks"), 1.6),
    "wood_panels": (lambda: _panels((0.55, 0.38, 0.22), "wood_panels", 8, vertical=True), 2.4),
    "floor_tiles": (lambda: _tiles((0.7, 0.68, 0.64), (0.42, 0.4, 0.38), "floor_tiles", 4), 2.0),
    "floor_wood": (lambda: _panels((0.5, 0.34, 0.2), "floor_wood", 6, vertical=False), 1.8),
    "carpet_grey": (lambda: _carpet((0.34, 0.34, 0.36), "carpet_grey"), 1.0),
    "carpet_red": (lambda: _carpet((0.45, 0.16, 0.14), "carpet_red"), 1.0),
    "ceiling": (lambda: _tiles((0.85, 0.85, 0.83), (0.8, 0.8, 0.78), "ceiling", 4), 2.4),
    "cabinet_grey": (lambda: _panels((0.46, 0.47, 0.5), "cabinet_grey", 2, vertical=True), 1.2),
    "cabinet_wood": (lambda: _panels((0.62, 0.45, 0.28), "cabinet_wood", 3, vertical=True), 1.2),
    "sofa_blue": (lambda: _fabric((0.16, 0.22, 0.45), "sofa_blue"), 0.5),
    "box_cardboard": (lambda: _plaster((0.6, 0.46, 0.3), "box_cardboard"), 0.8),
    "plant_green": (lambda: _carpet((0.12, 0.35, 0.12), "plant_green"), 0.4),
    # subjects' clothing: S1 dark, S2 light and striped
    "s1_jacket": (lambda: _fabric((0.06, 0.07, 0.11), "s1_jacket"), 0.6),
    "s1_jeans": (lambda: _fabric((0.07, 0.09, 0.16), "s1_jeans"), 0.6),
    "s1_hair": (lambda: _fabric((0.04, 0.03, 0.03), "s1_hair"), 0.3),
    "s2_shirt": (lambda: _fabric((0.72, 0.66, 0.55), "s2_shirt", stripe_px=16, stripe_gain=0.6), 0.6),
    "s2_trousers": (lambda: _fabric((0.36, 0.3, 0.2), "s2_trousers"), 0.6),
    "s2_hair": (lambda: _fabric((0.25, 0.15, 0.08), "s2_hair"), 0.3),
    "skin": (lambda: _fabric((0.62, 0.45, 0.36), "skin"), 0.3),
    "shoes": (lambda: _fabric((0.05, 0.05, 0.05), "shoes"), 0.3),
    "board": (_board, 1.0),
}


def texture_names() -> list[str]:
    """Every texture this module can make, sorted."""
    return sorted(_TEXTURES)


@functools.cache
def make_texture(name: str) -> Texture:
    """Make (once per process) the texture called ``name``.

    Raises:
        KeyError: ``name`` is not one of :func:`texture_names`.
    """
    generator, size_m = _TEXTURES[name]
    albedo = np.clip(generator(), 0.0, 1.0).astype(np.float32)
    return Texture(name=name, albedo=albedo, size_m=size_m)


@dataclasses.dataclass(frozen=True)
class TextureAtlas:
    """Textures packed for the renderer.

    Attributes:
        names: texture names; a texture's index in this tuple is its id in scene arrays.
        texels: flat float32 array: for texture ``t`` and mip level ``l`` the level's texels start
            at ``offsets[t, l]``, row-major, 4 floats each (R, G, B, Y).
        offsets: (T, MIP_LEVELS) int64 start of each level in ``texels`` (in floats).
        texels_per_m: (T,) float64 texels per metre on level 0.
        luma: the Y channel alone, one float per texel (level starts at ``offsets // 4``): the
            event camera's renders read four times less memory.
    """

    names: tuple[str, ...]
    texels: npt.NDArray[np.float32]
    offsets: npt.NDArray[np.int64]
    texels_per_m: npt.NDArray[np.float64]
    luma: npt.NDArray[np.float32]

    def index(self, name: str) -> int:
        """Id of texture ``name`` in this atlas."""
        return self.names.index(name)


def _pyramid(albedo: FloatImage) -> list[FloatImage]:
    luma = albedo @ LUMA_WEIGHTS
    level = np.concatenate([albedo, luma[..., None]], axis=2).astype(np.float32)
    levels = [level]
    while level.shape[0] > 1:
        level = 0.25 * (level[0::2, 0::2] + level[1::2, 0::2] + level[0::2, 1::2] + level[1::2, 1::2])
        levels.append(level.astype(np.float32))
    return levels


@functools.cache
def build_atlas(names: tuple[str, ...]) -> TextureAtlas:
    """Pack the named textures (in this order) with their mip pyramids into one atlas."""
    chunks: list[npt.NDArray[np.float32]] = []
    offsets = np.zeros((len(names), MIP_LEVELS), np.int64)
    cursor = 0
    for t, name in enumerate(names):
        for level_index, level in enumerate(_pyramid(make_texture(name).albedo)):
            offsets[t, level_index] = cursor
            chunks.append(level.reshape(-1))
            cursor += level.size
    texels_per_m = np.array([TEXTURE_SIZE / make_texture(name).size_m for name in names], np.float64)
    texels = np.concatenate(chunks)
    return TextureAtlas(
        names=names,
        texels=texels,
        offsets=offsets,
        texels_per_m=texels_per_m,
        luma=np.ascontiguousarray(texels[3::4]),
    )
