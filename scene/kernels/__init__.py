"""The camera stack's compiled code (numba; settings, cache and the compile notice in
`jit`): what a frame costs is two kernel calls for the image and one for the sensor.

================  =================================================================
module            job
================  =================================================================
`jit`             the `kernel` decorator, the on-disk cache, the compile notice
`raster`          convex polygons filled pixel for pixel as OpenCV fills them
`room`            the room's textured surfaces (`draw_room`)
`body`            the articulated body by the painter's algorithm (`draw_body`)
`sensor`          lens blur, vignetting, read noise, gain and 8-bit quantisation
================  =================================================================
"""
