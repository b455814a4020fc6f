"""The RGB camera: photons to an 8-bit rgb8 frame, as a machine-vision sensor makes it.

A Blackfly-S-like global-shutter sensor (EMVA 1288 model), exposed for the trigger's high time:

1. Optics: the lens blurs slightly (Gaussian PSF, ``psf_sigma_px``); the ideal render is warped
   into the camera's own rotated, offset image (the beam-splitter homography).
2. Photo-electrons: ``radiance * illumination * electrons_per_white`` per pixel and channel, times
   a fixed per-pixel response non-uniformity (PRNU), plus dark current with a fixed per-pixel
   pattern (DSNU) and a few hot pixels.
3. Noise: shot noise (variance = mean electrons) and read noise, drawn as one Gaussian
   (``N(mu, mu + read_noise^2)``, clipped at zero): the Poisson shape matters little where read
   noise dominates, and this is ~10x cheaper to draw for half a million pixels per frame.
4. Gain and ADC: analogue gain (auto gain towards a target brightness, limited to
   ``max_gain_db``), a 12-bit ADC with saturation at the full well, then the camera's gamma LUT to
   8 bits. In low light the gain runs out: frames stay dark, noise is amplified and the few
   electrons per pixel show as coarse quantisation steps.

Colour: each channel is exposed separately (no Bayer mosaic).
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numba
import numpy as np
import numpy.typing as npt

from enavi_sim.errors import SimError, require_positive

__all__ = ["RgbCamera", "RgbCameraParams"]

Float32Array = npt.NDArray[np.float32]
FloatArray = npt.NDArray[np.float64]
UInt8Array = npt.NDArray[np.uint8]


@dataclasses.dataclass(frozen=True)
class RgbCameraParams:
    """Knobs of the RGB sensor model.

    Attributes:
        electrons_per_white: photo-electrons of a white, lit surface in one exposure, normal light.
        full_well_e: saturation, electrons.
        read_noise_e: read noise, electrons (standard deviation).
        dark_current_e: mean dark signal per exposure, electrons.
        dsnu_e: fixed-pattern spread of the dark signal, electrons.
        prnu: fixed-pattern relative spread of the response.
        hot_pixel_fraction: pixels with a large dark signal.
        adc_bits: ADC resolution.
        max_gain_db: the largest analogue gain.
        target_mean_dn: auto gain aims at this mean 8-bit brightness.
        auto_gain_rate: fraction of the gain error (in dB) corrected per frame.
        gamma: the output LUT's exponent (1/2.2 is sRGB-like).
        psf_sigma_px: lens blur on the canvas, pixels (0: only the warp's bilinear resampling).
    """

    electrons_per_white: float = 6000.0
    full_well_e: float = 10500.0
    read_noise_e: float = 6.0
    dark_current_e: float = 1.0
    dsnu_e: float = 1.0
    prnu: float = 0.01
    hot_pixel_fraction: float = 2e-4
    adc_bits: int = 12
    max_gain_db: float = 24.0
    target_mean_dn: float = 105.0
    auto_gain_rate: float = 0.3
    gamma: float = 1.0 / 2.2
    psf_sigma_px: float = 0.0

    def __post_init__(self) -> None:
        """Refuse values the model cannot run with, naming the field."""
        require_positive(
            self, ("electrons_per_white", "full_well_e", "target_mean_dn", "gamma"), "RGB camera"
        )
        if not 8 <= self.adc_bits <= 16:
            msg = f"RGB camera adc_bits must be 8..16, got {self.adc_bits}"
            raise SimError(msg)
        if not 0.0 < self.auto_gain_rate <= 1.0:
            msg = f"RGB camera auto_gain_rate must be in (0, 1], got {self.auto_gain_rate}"
            raise SimError(msg)


_SWAP_XY = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


@numba.njit(cache=True, fastmath=True)
def _digitise(  # noqa: PLR0917 - a numba kernel
    image: Float32Array,
    noise: Float32Array,
    prnu: Float32Array,
    dark: Float32Array,
    electrons_scale: float,
    read_variance: float,
    full_well: float,
    dn_per_e: float,
    adc_max: float,
    lut: UInt8Array,
    out: UInt8Array,
) -> None:
    """Electrons, shot + read noise, saturation, gain, ADC and the gamma LUT, in one pass."""
    flat_image = image.reshape(-1)
    flat_noise = noise.reshape(-1)
    flat_prnu = prnu.reshape(-1)
    flat_dark = dark.reshape(-1)
    flat_out = out.reshape(-1)
    for i in range(flat_image.shape[0]):
        mean = flat_image[i] * electrons_scale * flat_prnu[i] + flat_dark[i]
        mean = max(mean, 0.0)
        electrons = mean + flat_noise[i] * math.sqrt(mean + read_variance)
        electrons = min(max(electrons, 0.0), full_well)
        code = min(electrons * dn_per_e + 0.5, adc_max)
        flat_out[i] = lut[int(code)]


class RgbCamera:
    """One RGB camera: fixed patterns drawn once, auto gain carried from frame to frame.

    Args:
        width: image width, pixels.
        height: image height, pixels.
        canvas_to_rgb: 3x3 homography from the rendered canvas to this camera's pixels.
        params: the sensor model.
        illumination: scene illumination relative to normal light.
        rng: seeded generator.
    """

    def __init__(
        self,
        width: int,
        height: int,
        canvas_to_rgb: FloatArray,
        *,
        params: RgbCameraParams,
        illumination: float,
        rng: np.random.Generator,
    ) -> None:
        self.width = width
        self.height = height
        self.params = params
        self._warp = canvas_to_rgb
        self._rng = rng
        self._electrons_scale = np.float32(illumination * params.electrons_per_white)
        shape = (height, width, 3)
        self._prnu = (1.0 + params.prnu * rng.standard_normal(shape)).astype(np.float32)
        dark = params.dark_current_e + params.dsnu_e * rng.standard_normal(shape)
        hot = rng.random((height, width)) < params.hot_pixel_fraction
        dark[hot] += rng.uniform(50.0, 400.0, size=(int(hot.sum()), 1))
        self._dark = np.maximum(dark, 0.0).astype(np.float32)
        self._adc_max = float((1 << params.adc_bits) - 1)
        self._unity_dn_per_e = self._adc_max / params.full_well_e
        levels = np.arange(1 << params.adc_bits, dtype=np.float64) / self._adc_max
        self._lut = np.clip(np.round(255.0 * levels**params.gamma), 0, 255).astype(np.uint8)
        self.gain_db: float | None = None

    def expose(self, canvas_radiance: Float32Array) -> UInt8Array:
        """Turn a rendered canvas into one published frame (H, W, 3) rgb8.

        Args:
            canvas_radiance: (canvas width, canvas height, 3) float32 linear RGB, column-major
                as the renderer paints it.
        """
        params = self.params
        blurred = canvas_radiance
        if params.psf_sigma_px > 0:
            blurred = np.asarray(
                cv2.GaussianBlur(canvas_radiance, (0, 0), sigmaX=params.psf_sigma_px), np.float32
            )
        # the canvas is stored transposed: swap x and y on the source side of the warp
        image: Float32Array = np.asarray(
            cv2.warpPerspective(
                blurred,
                self._warp @ _SWAP_XY,
                (self.width, self.height),
                flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_REPLICATE,
            ),
            dtype=np.float32,
        )
        noise: Float32Array = np.asarray(self._rng.standard_normal(image.shape, dtype=np.float32))
        frame = np.empty(image.shape, np.uint8)
        settle = 1
        if self.gain_db is None:
            # the camera ran before the recording started: let auto gain settle on this scene
            self.gain_db = self._gain_for(float(np.mean(image)) * float(self._electrons_scale))
            settle = 6
        for _ in range(settle):
            self._digitise(image, noise, frame)
            self._update_gain(float(frame.mean()))
        return frame

    def _digitise(self, image: Float32Array, noise: Float32Array, frame: UInt8Array) -> None:
        assert self.gain_db is not None
        params = self.params
        dn_per_e = self._unity_dn_per_e * 10.0 ** (self.gain_db / 20.0)
        _digitise(
            image,
            noise,
            self._prnu,
            self._dark,
            float(self._electrons_scale),
            params.read_noise_e**2,
            params.full_well_e,
            dn_per_e,
            self._adc_max,
            self._lut,
            frame,
        )

    def _gain_for(self, mean_electrons: float) -> float:
        """The gain (dB) that puts ``mean_electrons`` at the target brightness."""
        target_level = (self.params.target_mean_dn / 255.0) ** (1.0 / self.params.gamma)
        wanted_dn_per_e = target_level * self._adc_max / max(mean_electrons, 1e-6)
        gain_db = 20.0 * math.log10(max(wanted_dn_per_e / self._unity_dn_per_e, 1e-9))
        return min(max(gain_db, 0.0), self.params.max_gain_db)

    def _update_gain(self, mean_dn: float) -> None:
        assert self.gain_db is not None
        if mean_dn <= 0.5:
            error_db = self.params.max_gain_db
        else:
            # brightness after gamma scales as gain^gamma: convert the error back to linear gain
            error_db = 20.0 * math.log10(self.params.target_mean_dn / mean_dn) / self.params.gamma
        gain = self.gain_db + self.params.auto_gain_rate * error_db
        self.gain_db = min(max(gain, 0.0), self.params.max_gain_db)
