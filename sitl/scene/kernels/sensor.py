"""The sensor's per-pixel work, compiled (numba, `sitl.scene.kernels.jit`): lens blur,
then vignetting and exposure, read noise, gain, clipping and rounding to 8 bits, for
``sitl.scene.camera.CameraModel.capture``. Float32 throughout, as OpenCV's
``GaussianBlur`` and the numpy steps it replaces computed.
"""

from __future__ import annotations

import numpy as np

from sitl.scene.kernels.jit import kernel


@kernel
def blur(image, taps, out):
    """Separable blur of `image` (H × W float32) by the symmetric kernel `taps` (odd
    length, float32) along rows, then columns, the border replicated, into `out`."""
    h, w = image.shape
    r = len(taps) // 2
    rows = np.empty((h, w), np.float32)
    for y in range(h):
        for x in range(w):
            s = taps[r] * image[y, x]
            for k in range(1, r + 1):
                s += taps[r + k] * (image[y, max(x - k, 0)] + image[y, min(x + k, w - 1)])
            rows[y, x] = s
    for y in range(h):
        for x in range(w):
            s = taps[r] * rows[y, x]
            for k in range(1, r + 1):
                s += taps[r + k] * (rows[max(y - k, 0), x] + rows[min(y + k, h - 1), x])
            out[y, x] = s


@kernel
def expose(image, grey_per_radiance, noise_index, noise_table, gain, out):
    """The 8-bit frame `out` (H × W uint8) of a linear image (after the optics): grey
    levels grey_per_radiance · image, plus noise_table[noise_index] (read noise per
    pixel, row-major; none if noise_index is empty), times `gain`, clipped to 0..255,
    rounded half to even."""
    h, w = image.shape
    noisy = len(noise_index) > 0
    for y in range(h):
        for x in range(w):
            s = image[y, x] * grey_per_radiance[y, x]
            if noisy:
                s += noise_table[noise_index[y * w + x]]
            s *= gain
            out[y, x] = np.uint8(np.rint(min(max(s, np.float32(0.0)), np.float32(255.0))))


@kernel
def capture(image, taps, grey_per_radiance, noise_index, noise_table, gain, out):
    """`blur` (if `taps` is not empty) then `expose`, in one call."""
    if len(taps) > 1:
        blurred = np.empty_like(image)
        blur(image, taps, blurred)
        expose(blurred, grey_per_radiance, noise_index, noise_table, gain, out)
    else:
        expose(image, grey_per_radiance, noise_index, noise_table, gain, out)
