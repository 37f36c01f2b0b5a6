"""sitl.scene.normal: the quantiles against Python's and scipy's, entry by entry over the
camera's whole noise table (whose bits the datasets and flights depend on)."""

import statistics

import numpy as np
from scipy.special import ndtri

from sitl.scene.camera import _normal_quantiles
from sitl.scene.normal import normal_quantile

TABLE_P = (np.arange(1 << 16) + 0.5) / (1 << 16)


def test_quantiles_are_pythons_inv_cdf_bit_for_bit():
    inv_cdf = statistics.NormalDist().inv_cdf
    extremes = [1e-300, 1e-20, 1e-9, 0.02425, 0.075, 0.5 - 1e-12, 0.5, 0.925, 1 - 1e-12]
    p = np.concatenate((TABLE_P, extremes))
    expected = np.array([inv_cdf(v) for v in p.tolist()])
    assert normal_quantile(p).tobytes() == expected.tobytes()


def test_noise_table_is_the_one_scipy_gave():
    table = _normal_quantiles()
    assert table.dtype == np.float32
    assert table.tobytes() == ndtri(TABLE_P).astype(np.float32).tobytes()
    assert abs(float(np.var(table.astype(float))) - 1.0) < 2e-3   # the docstring's 0.2 %
