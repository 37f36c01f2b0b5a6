"""Standard normal quantiles for whole arrays, without scipy: the camera's read-noise
table (`sitl.scene.camera`) needs 2¹⁶ of them once per process, and importing
``scipy.special`` for them cost ~25 ms of every dataset run's start.

Wichura's algorithm AS241 (PPND16, Applied Statistics 37, 1988; relative error ~1e-16)
with the coefficients and the order of operations of Python's
``statistics.NormalDist.inv_cdf``, evaluated with numpy: the same float64 values as that
function, and, rounded to float32, the same table as ``scipy.special.ndtri`` gave
(tests/sitl/test_normal.py checks both for every entry).
"""

from __future__ import annotations

import numpy as np

# (numerator, denominator) polynomial coefficients, highest power first.
_CENTRAL = ((2.50908_09287_30122_6727e+3, 3.34305_75583_58812_8105e+4,
             6.72657_70927_00870_0853e+4, 4.59219_53931_54987_1457e+4,
             1.37316_93765_50946_1125e+4, 1.97159_09503_06551_4427e+3,
             1.33141_66789_17843_7745e+2, 3.38713_28727_96366_6080e+0),
            (5.22649_52788_52854_5610e+3, 2.87290_85735_72194_2674e+4,
             3.93078_95800_09271_0610e+4, 2.12137_94301_58659_5867e+4,
             5.39419_60214_24751_1077e+3, 6.87187_00749_20579_0830e+2,
             4.23133_30701_60091_1252e+1, 1.0))
_INTERMEDIATE = ((7.74545_01427_83414_07640e-4, 2.27238_44989_26918_45833e-2,
                  2.41780_72517_74506_11770e-1, 1.27045_82524_52368_38258e+0,
                  3.64784_83247_63204_60504e+0, 5.76949_72214_60691_40550e+0,
                  4.63033_78461_56545_29590e+0, 1.42343_71107_49683_57734e+0),
                 (1.05075_00716_44416_84324e-9, 5.47593_80849_95344_94600e-4,
                  1.51986_66563_61645_71966e-2, 1.48103_97642_74800_74590e-1,
                  6.89767_33498_51000_04550e-1, 1.67638_48301_83803_84940e+0,
                  2.05319_16266_37758_82187e+0, 1.0))
_TAIL = ((2.01033_43992_92288_13265e-7, 2.71155_55687_43487_57815e-5,
          1.24266_09473_88078_43860e-3, 2.65321_89526_57612_30930e-2,
          2.96560_57182_85048_91230e-1, 1.78482_65399_17291_33580e+0,
          5.46378_49111_64114_36990e+0, 6.65790_46435_01103_77720e+0),
         (2.04426_31033_89939_78564e-15, 1.42151_17583_16445_88870e-7,
          1.84631_83175_10054_68180e-5, 7.86869_13114_56132_59100e-4,
          1.48753_61290_85061_48525e-2, 1.36929_88092_27358_05310e-1,
          5.99832_20655_58879_37690e-1, 1.0))


def _ratio(coefficients: tuple[tuple[float, ...], tuple[float, ...]], r: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator polynomials at r, by Horner's rule."""
    out = []
    for poly in coefficients:
        acc = poly[0] * r + poly[1]
        for c in poly[2:]:
            acc = acc * r + c
        out.append(acc)
    return out[0], out[1]


def normal_quantile(p: np.ndarray) -> np.ndarray:
    """Φ⁻¹(p), the standard normal quantile of each probability in p (float64, 0 < p < 1)."""
    p = np.asarray(p, float)
    q = p - 0.5
    x = np.empty_like(p)
    central = np.abs(q) <= 0.425
    qc = q[central]
    num, den = _ratio(_CENTRAL, 0.180625 - qc * qc)
    x[central] = num * qc / den
    qt, pt = q[~central], p[~central]
    r = np.sqrt(-np.log(np.where(qt <= 0.0, pt, 1.0 - pt)))
    tail = np.empty_like(r)
    near = r <= 5.0
    num, den = _ratio(_INTERMEDIATE, r[near] - 1.6)
    tail[near] = num / den
    num, den = _ratio(_TAIL, r[~near] - 5.0)
    tail[~near] = num / den
    x[~central] = np.where(qt < 0.0, -tail, tail)
    return x
