"""Sensor geometry for the EVT 3.0 decoder: the sensor sizes it can address and :class:`PixelMap`.

A :class:`PixelMap` says where each sensor pixel's events go in the 2-channel (ON, OFF) histogram
that :meth:`enavi_sync.codec.evt3.Evt3Decoder.decode_window` fills: integer binning, a crop, a
flip or any warp given as a lookup table. The decoder's kernels read it as tables of flat output
offsets, built here once per histogram layout and cached.
"""

from __future__ import annotations

from typing import Any, Final

import numpy as np
import numpy.typing as npt

from enavi_sync.codec import _evt3_decode as _dec

__all__ = ["MAX_SENSOR_SIZE", "PixelMap", "sensor_size", "sensor_size_problem", "whole_number"]

MAX_SENSOR_SIZE: Final = 2048
"""Largest sensor width or height EVT 3.0 can address (11-bit x and y)."""


def whole_number(name: str, value: Any) -> int:
    """``value`` as an int if it is an integer (Python or NumPy, not bool); else TypeError.

    ``int()`` would turn 1.5 into 1 and ``"640"`` into 640: a size given as a float or a string
    is a caller's mistake, said here rather than decoded with.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        msg = f"{name} must be an integer, not {type(value).__name__} {value!r}"
        raise TypeError(msg)
    return int(value)


def sensor_size(width: Any, height: Any) -> tuple[int, int]:
    """Checked (width, height) of a sensor EVT 3.0 can address: TypeError or ValueError."""
    checked = (whole_number("width", width), whole_number("height", height))
    if not all(0 < side <= MAX_SENSOR_SIZE for side in checked):
        msg = f"sensor size {width}x{height} outside 1..{MAX_SENSOR_SIZE} (EVT 3.0 has 11-bit addresses)"
        raise ValueError(msg)
    return checked


def sensor_size_problem(size: tuple[int, int]) -> str | None:
    """Why ``size`` (width, height) cannot be an EVT 3.0 sensor's, or None when it can.

    EVT 3.0 addresses x and y with 11 bits: each side is a whole number in 1..2048.
    """
    width, height = size
    whole = all(isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) for v in size)
    if whole and 0 < width <= MAX_SENSOR_SIZE and 0 < height <= MAX_SENSOR_SIZE:
        return None
    return f"sensor size {width}x{height} outside 1..{MAX_SENSOR_SIZE}"


class PixelMap:
    """Where each sensor pixel's events go in a 2-channel (ON, OFF) output histogram.

    Make one with :meth:`binned` (integer binning, e.g. 1280x720 -> 320x180), :meth:`separable`
    (any per-column and per-row mapping: crops, flips, binning of a crop) or :meth:`from_lut`
    (one output pixel per sensor pixel: warps). An output pixel of -1 drops the sensor pixel.
    A map is immutable and may be shared between decoders and threads.

    Attributes:
        sensor_width, sensor_height: the sensor size the map is for.
        out_width, out_height: the output histogram size.
    """

    def __init__(
        self,
        sensor_width: int,
        sensor_height: int,
        out_width: int,
        out_height: int,
        *,
        column_of_x: npt.ArrayLike | None = None,
        row_of_y: npt.ArrayLike | None = None,
        lut: npt.ArrayLike | None = None,
    ) -> None:
        sizes = sensor_size(sensor_width, sensor_height)
        self.sensor_width: Final = sizes[0]
        self.sensor_height: Final = sizes[1]
        self.out_width: Final = whole_number("out_width", out_width)
        self.out_height: Final = whole_number("out_height", out_height)
        if self.out_width <= 0 or self.out_height <= 0:
            msg = f"output size {out_width}x{out_height} must be positive"
            raise ValueError(msg)
        self._tables: dict[
            tuple[int, int, int, int],
            tuple[npt.NDArray[np.int32], npt.NDArray[np.int32], npt.NDArray[np.int32] | None],
        ] = {}
        if lut is not None:
            table = np.asarray(lut)
            if table.shape != (self.sensor_height, self.sensor_width) or table.dtype.kind not in "iu":
                msg = f"lut must be an integer array of shape {(self.sensor_height, self.sensor_width)}"
                raise ValueError(msg)
            flat = table.astype(np.int64).reshape(-1)
            if flat.size and (flat.min() < -1 or flat.max() >= self.out_width * self.out_height):
                msg = f"lut entries must be -1 or a flat index below {self.out_width * self.out_height}"
                raise ValueError(msg)
            self._lut: npt.NDArray[np.int64] | None = flat
            self._columns = self._rows = np.empty(0, np.int64)
        else:
            self._lut = None
            self._columns = self._checked_axis(column_of_x, self.sensor_width, self.out_width, "column_of_x")
            self._rows = self._checked_axis(row_of_y, self.sensor_height, self.out_height, "row_of_y")

    @staticmethod
    def _checked_axis(
        values: npt.ArrayLike | None, size: int, out_size: int, name: str
    ) -> npt.NDArray[np.int64]:
        if values is None:
            msg = f"{name} is required without a lut"
            raise ValueError(msg)
        axis = np.asarray(values)
        if axis.shape != (size,) or axis.dtype.kind not in "iu":
            msg = f"{name} must be an integer array of shape ({size},)"
            raise ValueError(msg)
        axis = axis.astype(np.int64)
        if axis.size and (axis.min() < -1 or axis.max() >= out_size):
            msg = f"{name} entries must be -1 or below {out_size}"
            raise ValueError(msg)
        return axis

    @classmethod
    def binned(cls, sensor_width: int, sensor_height: int, out_width: int, out_height: int) -> PixelMap:
        """Integer binning: output pixel (x // fx, y // fy), fx = sensor_width / out_width.

        Raises:
            ValueError: the sizes are not integer multiples.
        """
        if out_width <= 0 or out_height <= 0 or sensor_width % out_width or sensor_height % out_height:
            msg = (
                f"binning needs integer factors: {sensor_width}x{sensor_height} -> "
                f"{out_width}x{out_height}; use PixelMap.separable for a crop"
            )
            raise ValueError(msg)
        fx = sensor_width // out_width
        fy = sensor_height // out_height
        return cls(
            sensor_width,
            sensor_height,
            out_width,
            out_height,
            column_of_x=np.arange(sensor_width) // fx,
            row_of_y=np.arange(sensor_height) // fy,
        )

    @classmethod
    def separable(
        cls,
        column_of_x: npt.ArrayLike,
        row_of_y: npt.ArrayLike,
        out_width: int,
        out_height: int,
    ) -> PixelMap:
        """Output pixel (column_of_x[x], row_of_y[y]); -1 in either drops the pixel.

        The sensor size is the lengths of the two arrays. For a crop from (x0, y0) binned by f:
        ``column_of_x = np.where((x >= x0) & (x < x0 + f * out_width), (x - x0) // f, -1)``.
        """
        columns = np.asarray(column_of_x)
        rows = np.asarray(row_of_y)
        return cls(columns.size, rows.size, out_width, out_height, column_of_x=columns, row_of_y=rows)

    @classmethod
    def from_lut(cls, lut: npt.ArrayLike, out_width: int, out_height: int) -> PixelMap:
        """One output pixel per sensor pixel: ``lut[y, x] = row * out_width + column``, or -1.

        The sensor size is the LUT's shape (height, width). Random access into a large LUT is
        slower than a separable map; use :meth:`separable` where the mapping allows it.
        """
        table = np.asarray(lut)
        if table.ndim != 2:
            msg = f"lut must be 2-D (sensor_height, sensor_width), got shape {table.shape}"
            raise ValueError(msg)
        return cls(table.shape[1], table.shape[0], out_width, out_height, lut=table)

    def _kernel_tables(
        self, stride_row: int, stride_column: int, on_offset: int, off_offset: int
    ) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.int32], npt.NDArray[np.int32] | None]:
        """The kernel's tables, with a histogram layout's strides and channel offsets folded in."""
        key = (stride_row, stride_column, on_offset, off_offset)
        cached = self._tables.get(key)
        if cached is not None:
            return cached
        width, height = self.sensor_width, self.sensor_height
        x = np.arange(2048)
        # Indexed by an ADDR_X payload: x in bits 10..0, polarity in bit 11.
        channel = np.where(np.arange(4096) >> 11, on_offset, off_offset)
        if self._lut is None:
            columns = np.full(2048, _dec.OUT_OF_BOUNDS, dtype=np.int64)
            columns[:width] = np.where(self._columns >= 0, self._columns * stride_column, _dec.UNMAPPED)
            rows = np.full(2048, _dec.OUT_OF_BOUNDS, dtype=np.int64)
            rows[:height] = np.where(self._rows >= 0, self._rows * stride_row, _dec.UNMAPPED)
            columns_twice = np.tile(columns, 2)
            payload_offset = np.where(columns_twice >= 0, columns_twice + channel, columns_twice)
            lut = None
        else:
            # 2048 columns per sensor row (any 11-bit x), one more row for any y >= height.
            rows = np.where(x < height, x, height) * 2048
            table = np.full((height + 1, 2048), _dec.OUT_OF_BOUNDS, dtype=np.int64)
            out_row, out_column = np.divmod(self._lut.reshape(height, width), self.out_width)
            table[:height, :width] = np.where(
                self._lut.reshape(height, width) >= 0,
                out_row * stride_row + out_column * stride_column,
                _dec.UNMAPPED,
            )
            payload_offset = channel
            lut = table.reshape(-1).astype(np.int32)
        cached = (rows.astype(np.int32), payload_offset.astype(np.int32), lut)
        self._tables[key] = cached
        return cached
