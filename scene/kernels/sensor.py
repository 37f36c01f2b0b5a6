"""The sensor's per-pixel work, compiled (numba, `scene.kernels.jit`): lens blur,
then vignetting and exposure, read noise, gain, clipping and rounding to 8 bits, for
``scene.camera.CameraModel.capture``. Float32 throughout, as OpenCV's
``GaussianBlur`` and the numpy steps it replaces computed.
"""

from __future__ import annotations

import numpy as np

from scene.kernels.jit import kernel


@kernel
def blur(image, taps, out):
    """Separable blur of `image` (H × W float32) by the symmetric kernel `taps` (odd
    length, float32) along rows, then columns, the border replicated, into `out`. Each
    output sums centre tap first, then the pairs outward, as OpenCV's symmetric filters
    do; the inner loops run along rows, so that they vectorise."""
    h, w = image.shape
    r = len(taps) // 2
    padded = np.empty(w + 2 * r, np.float32)
    rows = np.empty((h, w), np.float32)
    for y in range(h):
        padded[r:r + w] = image[y]
        padded[:r] = image[y, 0]
        padded[r + w:] = image[y, w - 1]
        acc, centre = rows[y], padded[r:r + w]
        for x in range(w):
            acc[x] = taps[r] * centre[x]
        for k in range(1, r + 1):
            # Views, so that the indices are plainly non-negative and the loop vectorises.
            t, left, right = taps[r + k], padded[r - k:r - k + w], padded[r + k:r + k + w]
            for x in range(w):
                acc[x] += t * (left[x] + right[x])
    for y in range(h):
        acc = out[y]
        centre = rows[y]
        for x in range(w):
            acc[x] = taps[r] * centre[x]
        for k in range(1, r + 1):
            t = taps[r + k]
            above, below = rows[max(y - k, 0)], rows[min(y + k, h - 1)]
            for x in range(w):
                acc[x] += t * (above[x] + below[x])


@kernel
def expose(image, grey_per_radiance, noise_index, noise_table, gain, out):
    """The 8-bit frame `out` (H × W uint8) of a linear image (after the optics): grey
    levels grey_per_radiance · image, plus noise_table[noise_index] (read noise per
    pixel, row-major; none if noise_index is empty), times `gain`, clipped to 0..255,
    rounded half to even."""
    h, w = image.shape
    noisy = len(noise_index) > 0
    zero, full = np.float32(0.0), np.float32(255.0)
    signal = np.empty(w, np.float32)
    for y in range(h):
        # Three passes per row: the table lookup does not vectorise, the others do.
        for x in range(w):
            signal[x] = image[y, x] * grey_per_radiance[y, x]
        if noisy:
            noise = noise_index[y * w:(y + 1) * w]
            for x in range(w):
                signal[x] += noise_table[noise[x]]
        for x in range(w):
            out[y, x] = np.uint8(np.rint(min(max(signal[x] * gain, zero), full)))


@kernel
def capture(image, taps, grey_per_radiance, noise_index, noise_table, gain, out):
    """`blur` (if `taps` is not empty) then `expose`, in one call."""
    if len(taps) > 1:
        blurred = np.empty_like(image)
        blur(image, taps, blurred)
        expose(blurred, grey_per_radiance, noise_index, noise_table, gain, out)
    else:
        expose(image, grey_per_radiance, noise_index, noise_table, gain, out)
