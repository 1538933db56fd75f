"""Sensor noise: depth noise models (``none``, ``redwood``, ``redwood+``) and material effects.

Depth noise follows the Redwood model (Choi et al., "Robust reconstruction of indoor scenes",
simdepth.py) as habitat-sim's ``RedwoodDepthNoiseModel`` implements it, so that agents
trained here see the same corruption as agents trained in Habitat:

1. pixel jitter: each pixel reads from ``(j, i) + round(0.25·m·N(0, 1))`` (per axis, clamped
   to the image), m the noise multiplier;
2. even-pixel snapping: the depth is read at ``(y - y % 2, x - x % 2)`` of the jittered
   pixel (the sensor's half-resolution depth);
3. depth ≥ T (10 m in Habitat) is returned as 0 ("zeroing"); ``redwood+`` truncates it to T
   instead, as Dey et al. propose for the hybrid planner (and never reports beyond T);
4. distortion: the depth is divided by a factor looked up in an 80×80×5 table of 8×6-pixel
   blocks of a 640×480 image and 5 depth bins centred at 1, 3, 5, 7, 9 m, linearly
   interpolated between bins (clamped outside 1–9 m). Other image sizes are mapped onto
   640×480 with ``X = int(x / (W - 1) · 639 + 0.5)``, ``Y = int(y / (H - 1) · 479 + 0.5)``
   from the *jittered, unsnapped* pixel, as Habitat does; a factor of 0 (the table's border)
   gives no return;
5. disparity quantisation: ``q = round(8 · (35.130 / d + 0.027778·m·N(0, 1)))`` and the
   depth ``35.130 · 8 / q`` (0 where q ≤ 0).

A pixel that is 0 on input (no return) stays 0. The published table cannot be shipped with
hybridnav, so a built-in fit of it is used (`fitted_distortion_table`), chosen by name:
``fit-v2`` (the default) is, per depth bin, a Legendre polynomial of degree ≤ 8 in the column
and ≤ 4 in the row coordinate, the 9 m bin's region of factor 1 as an exact rule, and a seeded
procedural residual with the spread of the table's own; ``fit-v1`` (what runs made before
fit-v2 used, kept bit for bit) is a 60-coefficient polynomial of degree ≤ 4 and ≤ 2 alone.
Both keep the table's zero border as an exact rule. A user with habitat-sim can point to the
real table with ``RedwoodNoise(table_path=...)`` or the ``HYBRIDNAV_REDWOOD_TABLE`` variable.

Materials (`apply_materials`) are a separate stage because they are what the physical sensor
does in every noise setting, ``none`` included, while noiseless ground truth stays available.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import sys
import threading
import warnings
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
from scipy.special import ndtr, ndtri

from hybridnav.scenes.scene import Material

__all__ = [
    "DEFAULT_REDWOOD_FIT",
    "DEPTH_NOISE_NAMES",
    "REDWOOD_FITS",
    "TABLE_ENV_VAR",
    "DepthNoise",
    "NoDepthNoise",
    "RedwoodNoise",
    "SensorMaterials",
    "apply_materials",
    "distortion_unit_mask",
    "distortion_zero_mask",
    "fit_distortion_coefficients",
    "fit_residual_statistics",
    "fitted_distortion_table",
    "load_distortion_table",
    "make_depth_noise",
]

DEPTH_NOISE_NAMES = ("none", "redwood", "redwood+")
_GLASS, _DARK = int(Material.GLASS), int(Material.DARK)
TABLE_ENV_VAR = "HYBRIDNAV_REDWOOD_TABLE"
REDWOOD_FITS = ("fit-v1", "fit-v2")  # the built-in fits of the distortion table
DEFAULT_REDWOOD_FIT = "fit-v2"

# Constants of the Redwood model (Habitat's values).
_JITTER_SIGMA_PX = 0.25  # pixel jitter, per unit of the multiplier
_DISPARITY_BASELINE = 35.130  # depth · disparity
_DISPARITY_SIGMA = 0.027778  # disparity noise, per unit of the multiplier
_SUBPIXEL = 8.0  # disparity is quantised to 1/8
_TABLE_ROWS, _TABLE_COLS, _TABLE_BINS = 80, 80, 5
_TABLE_IMAGE_W, _TABLE_IMAGE_H = 640, 480
_BLOCK_W, _BLOCK_H = _TABLE_IMAGE_W // _TABLE_COLS, _TABLE_IMAGE_H // _TABLE_ROWS  # 8, 6

# -- the parametric distortion tables ---------------------------------------------------------
# Terms (i, j): P_i(u) · P_j(v), Legendre polynomials, u the block column and v the block row
# mapped to [-1, 1] at block centres. Produced by `fit_distortion_coefficients` on habitat-sim's
# redwood-depth-dist-model.npy (least squares over its nonzero entries); the test suite refits
# the shared copy and checks these numbers and the fit error.
#
# fit-v1: 12 terms of total degree <= 4 (<= 2 in v), the same cells for every bin. The runs
# committed before fit-v2 were made with it, so its numbers and arithmetic must not change.
_FIT_TERMS = tuple((i, j) for i in range(5) for j in range(3) if i + j <= 4)  # 12 terms
_FIT_COEFFS = np.array(
    [
        [9.9926473e-01, 1.3836199e-04, -3.1053383e-04, -2.5553954e-04, 7.4400591e-04,
         1.1317372e-05, 2.1524225e-03, -2.4545101e-04, -1.5130679e-03, -2.4670945e-03,
         -6.1677850e-04, -6.8256343e-04],
        [1.0016931e+00, 2.5232905e-03, -4.3035957e-03, 4.4688553e-06, 5.4868084e-04,
         -1.1260355e-04, 1.9423903e-02, 1.0657565e-04, -1.7017096e-02, -5.8635205e-03,
         -4.1170003e-03, -4.5698777e-03],
        [1.0057039e+00, 6.6932781e-03, -4.5729105e-03, 4.2834807e-03, 2.5917076e-03,
         8.6843637e-04, 4.0336781e-02, -1.0070195e-03, -3.5583493e-02, -1.1465990e-02,
         -3.2494238e-03, -9.2130718e-03],
        [1.0073040e+00, 1.2541090e-02, -6.8623980e-03, 3.6217666e-03, 1.9428456e-03,
         -2.8755460e-03, 5.5446381e-02, 5.7743867e-03, -5.8442884e-02, -2.0339449e-02,
         -6.1216046e-03, -1.8867772e-02],
        [9.9476139e-01, 9.5790622e-03, -1.0861439e-02, 8.1960206e-03, -5.0816057e-03,
         -2.0140330e-02, 3.7499243e-02, -1.5948952e-03, -5.3514867e-02, -2.4323919e-02,
         -2.2697801e-02, -3.4933460e-02],
    ]
)  # fmt: skip

# fit-v2 (see `fitted_distortion_table` for why): 45 terms, degree <= 8 in u and <= 4 in v, fitted
# per bin, the 9 m bin without its unit region (`distortion_unit_mask`); then a procedural
# residual with the table's residual spread: per-bin RMS, correlation between the bins (over the
# blocks every bin fits), and a separable first-order recursive filter whose coefficients give
# about the table residual's lag-1 autocorrelation along a row and a column (bins averaged).
# Produced by `fit_distortion_coefficients(table, "fit-v2")` and `fit_residual_statistics`.
# The 9 m bin's coefficients are large: nothing constrains its polynomial in the unit region,
# which the rule overwrites.
_FIT_V2_TERMS = tuple((i, j) for i in range(9) for j in range(5))  # 45 terms
_FIT_V2_COEFFS = np.array(
    [
        [9.9959861e-01, 1.4179622e-04, 1.4394515e-03, -4.7542953e-05, -1.2110064e-04,
         8.3294156e-04, 6.3632131e-04, 6.9431886e-03, -2.6100200e-04, 1.1634126e-03, 3.6455327e-03,
         -3.4069085e-06, 6.2178411e-03, 1.4165120e-03, -7.0379208e-04, -3.2091370e-04,
         -8.0739839e-04, 1.4290946e-02, 6.0927104e-05, 1.7892976e-03, 1.5078423e-03,
         -2.6157917e-06, 9.0859599e-03, -2.8497279e-04, 3.2473677e-03, 3.6699776e-03,
         -6.0205622e-04, 1.8111002e-02, 9.0248473e-04, 8.2257242e-03, 1.0747651e-03, 4.5961341e-04,
         1.0516422e-02, -3.0426060e-04, -2.7300383e-03, 7.2759985e-04, 1.9476895e-04,
         1.5762661e-02, 6.5080151e-04, -5.7152441e-03, 2.0408476e-03, -9.3101921e-05,
         -7.9156860e-04, -1.1995919e-03, 1.7277336e-03],
        [1.0023602e+00, 3.3948189e-03, -2.3490085e-05, 4.9130575e-04, -2.4740063e-05,
         3.1813555e-03, 2.6567990e-03, 1.7840516e-02, -1.8343560e-03, 5.3764648e-03, 2.2273494e-02,
         3.3889797e-03, 1.5878513e-03, -1.4408337e-03, -1.8485146e-03, 8.2405971e-04,
         -3.6046410e-04, 4.0898336e-02, -4.2011965e-03, 1.2917837e-02, -6.7359213e-04,
         4.9760584e-03, 1.5341171e-02, -4.0654225e-03, 1.2006808e-02, 1.1162705e-02, 4.5060723e-03,
         5.2057580e-02, -7.0751042e-03, 2.2147156e-02, 3.3839997e-04, 1.3153045e-03, 2.9068877e-02,
         -5.2015289e-03, 3.4102058e-03, 5.4028735e-03, 2.2058218e-03, 3.6659330e-02,
         -2.6963109e-03, -4.4318312e-03, 1.9534166e-03, 1.4534327e-03, 7.0542036e-03,
         -2.0293164e-03, 2.1968113e-03],
        [1.0075205e+00, 7.6741511e-03, 3.1438808e-03, 1.2421203e-03, -1.6260084e-03, 1.2416748e-02,
         3.9532111e-03, 3.4532759e-02, -4.3444656e-03, 1.5286029e-02, 4.8823286e-02, 2.3468239e-03,
         9.8076698e-04, -1.0475260e-03, 1.6240828e-03, 4.9659891e-03, -1.3837376e-03,
         7.2049339e-02, -1.0630353e-02, 3.2369141e-02, 2.2395438e-03, 5.0739262e-03, 3.1458162e-02,
         -6.9353921e-03, 2.5437166e-02, 2.5798625e-02, 8.9937678e-04, 9.8229714e-02,
         -1.4684435e-02, 4.8977879e-02, 5.8566776e-03, 5.2294666e-04, 6.4308863e-02,
         -1.0712182e-02, 1.8407698e-02, 1.4128322e-02, -1.3332883e-03, 6.8868889e-02,
         -9.0247031e-03, -1.1974728e-03, 4.7699259e-03, -5.5683525e-05, 2.0317539e-02,
         -7.7872134e-03, 1.2518999e-02],
        [1.0069144e+00, 1.0633392e-02, -4.9874245e-03, -2.9095723e-03, -6.3177186e-03,
         6.6388500e-03, -3.6387639e-03, 1.9123034e-02, -1.3110859e-02, 8.9370157e-03,
         5.4446990e-02, -3.2391854e-03, -4.6168443e-02, -1.5665790e-02, -1.1182984e-02,
         -1.3145948e-02, -1.6552574e-02, 5.0641072e-02, -2.0299939e-02, 3.0627528e-02,
         -2.0376278e-02, -1.0093021e-02, -1.4522424e-02, -2.8548539e-02, 2.4267827e-02,
         1.3396771e-02, -1.3063683e-02, 8.9236169e-02, -2.0969710e-02, 4.8373193e-02,
         -6.3981643e-03, -2.1289648e-02, 4.7219609e-02, -2.1381059e-02, 1.5929235e-02,
         1.4517931e-02, -1.0232284e-02, 6.4957191e-02, -1.0672081e-02, -1.1761491e-02,
         -1.3397453e-03, -1.1962846e-02, 8.4466482e-03, -1.6003883e-02, 6.7620779e-03],
        [1.0695574e+00, -9.5186488e-02, 2.2370874e-01, -8.1635092e-02, 1.1733827e-01,
         2.3285596e-01, -2.9960443e-01, 6.6691370e-01, -1.7970904e-01, 3.4923424e-01,
         3.4333069e-01, -4.0486449e-01, 9.3063493e-01, -3.0721967e-01, 5.2206657e-01,
         3.3581878e-01, -4.8132555e-01, 1.1255687e+00, -2.7295574e-01, 6.0714462e-01,
         2.8759614e-01, -3.8819249e-01, 1.0868254e+00, -2.9702456e-01, 6.1932970e-01,
         2.8324726e-01, -2.7769898e-01, 9.2389633e-01, -1.3859213e-01, 5.0907783e-01,
         1.6175273e-01, -1.8859123e-01, 6.6314589e-01, -1.4050197e-01, 3.2244711e-01,
         1.0679382e-01, -5.9206142e-02, 3.5120445e-01, -3.0649746e-02, 1.4209161e-01,
         3.5879194e-02, -3.2339511e-02, 1.6492899e-01, -2.5004462e-02, 7.8218120e-02],
    ]
)  # fmt: skip
_FIT_V2_RESIDUAL_RMS = np.array([1.33021e-03, 2.49399e-03, 3.93192e-03, 6.60566e-03, 8.46605e-03])
_FIT_V2_RESIDUAL_CORR = np.array(
    [
        [1.0000, 0.6231, 0.4286, 0.2746, 0.2288],
        [0.6231, 1.0000, 0.7309, 0.4964, 0.4309],
        [0.4286, 0.7309, 1.0000, 0.6719, 0.5495],
        [0.2746, 0.4964, 0.6719, 1.0000, 0.4732],
        [0.2288, 0.4309, 0.5495, 0.4732, 1.0000],
    ]
)  # fmt: skip
_FIT_V2_FILTER = (0.64, 0.75)  # recursive filter coefficients along a row (u), a column (v)
_FIT_V2_SEED = 0  # PCG64 seed of the residual's white noise
_FIT_V2_BURN_IN = 64  # blocks of filter run-in before the table's first row and column

# The 9 m bin's unit region, by rows: columns [1, end) from row 2, [start, 76) from row 3 (76:
# none), [start, end) from row 68, less the holes, where the table does have a factor.
_UNIT_LEFT_END = (
    12, 11, 10, 10, 11, 11, 9, 9, 9, 9, 10, 9, 9, 8, 9, 9, 8, 8, 8, 7, 7, 6, 7, 8, 7, 7, 6, 8, 7,
    7, 7, 6, 6, 5, 5, 4, 4, 4, 5, 4, 3, 3, 3, 3, 2, 2,
)  # fmt: skip
_UNIT_RIGHT_START = (
    58, 58, 58, 58, 58, 60, 60, 61, 63, 64, 65, 65, 67, 68, 68, 69, 69, 69, 69, 69, 68, 69, 71,
    71, 71, 75, 75, 75, 75, 75, 75, 75, 75, 76, 76, 76, 76, 76, 76, 76, 76, 76, 76, 76, 76, 76,
    74, 73, 72, 72, 72, 72, 72, 72, 72, 71, 71, 70, 70, 69, 68, 68, 67, 65, 63, 63, 62, 61, 61,
    61, 59, 57, 57, 57, 57,
)  # fmt: skip
_UNIT_PATCH = (
    (17, 22), (16, 22), (16, 22), (15, 22), (15, 23), (15, 28), (14, 24), (13, 28), (13, 28),
    (13, 29),
)  # fmt: skip
_UNIT_HOLES = (
    (3, 2), (5, 7), (6, 3), (6, 7), (7, 1), (7, 2), (8, 1), (8, 2), (9, 2), (9, 6), (28, 4),
    (32, 2), (33, 2), (54, 74), (73, 25), (73, 26), (74, 58), (75, 23), (75, 24), (75, 26),
    (76, 24), (76, 25), (77, 25),
)  # fmt: skip
_FIT_NAMES_TERMS = {"fit-v1": _FIT_TERMS, "fit-v2": _FIT_V2_TERMS}


def _check_fit(fit: object) -> str:
    """`fit` if it names a built-in fit, else a ValueError listing them."""
    if not isinstance(fit, str) or fit not in REDWOOD_FITS:
        raise ValueError(
            f"unknown Redwood table fit {fit!r}; choose one of "
            + ", ".join(map(repr, REDWOOD_FITS))
            + " (the built-in fits), or give habitat-sim's table file as table_path"
        )
    return fit


def distortion_zero_mask() -> np.ndarray:
    """(80, 80) bool: the blocks where the published table is 0 (no return), as a rule.

    The table has no data at its border: block rows 0–1 and 78–79, block column 0 and
    columns 76–79, and block row 2 from column 55 on. The rule matches every bin exactly.
    """
    r, c = np.mgrid[0:_TABLE_ROWS, 0:_TABLE_COLS]
    return (r < 2) | (r >= 78) | (c < 1) | (c >= 76) | ((r == 2) & (c >= 55))


def distortion_unit_mask() -> np.ndarray:
    """(80, 80) bool: the blocks where the published table's 9 m bin is exactly 1, as a rule.

    There the table applies no distortion at 9 m (a strip along the left edge, the right edge
    above and below the middle, a patch at the bottom left: the calibration had no factor for
    them at that distance, presumably), while next to it the factor is a few per cent off 1.
    A smooth fit blurs that edge; fit-v2 keeps the region exact instead. The rule matches the
    table exactly.
    """
    mask = np.zeros((_TABLE_ROWS, _TABLE_COLS), bool)
    for row, end in enumerate(_UNIT_LEFT_END, start=2):
        mask[row, 1:end] = True
    for row, start in enumerate(_UNIT_RIGHT_START, start=3):
        mask[row, start:76] = True
    for row, (start, end) in enumerate(_UNIT_PATCH, start=68):
        mask[row, start:end] = True
    for row, col in _UNIT_HOLES:
        mask[row, col] = False
    return mask & ~distortion_zero_mask()


def _fit_basis(terms: tuple[tuple[int, int], ...] = _FIT_TERMS) -> np.ndarray:
    """(80, 80, n_terms) Legendre basis at the block centres (rows = v, columns = u)."""
    x = (np.arange(_TABLE_COLS) + 0.5) / (_TABLE_COLS / 2) - 1.0
    y = (np.arange(_TABLE_ROWS) + 0.5) / (_TABLE_ROWS / 2) - 1.0
    max_i = max(i for i, _ in terms)
    max_j = max(j for _, j in terms)
    vu = np.polynomial.legendre.legvander(x, max_i)  # (80, max_i + 1)
    vv = np.polynomial.legendre.legvander(y, max_j)
    return np.stack([vv[:, j][:, None] * vu[:, i][None, :] for i, j in terms], axis=-1)


def _fit_cells(fit: str) -> np.ndarray:
    """(80, 80, 5) bool: the blocks each bin of `fit` is fitted on (and has a residual on)."""
    cells = np.repeat(~distortion_zero_mask()[..., None], _TABLE_BINS, axis=-1)
    if fit == "fit-v2":
        cells[..., -1] &= ~distortion_unit_mask()
    return cells


def _orthogonal_part(field: np.ndarray, cells: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """(80, 80, 5): each bin of `field` less its least-squares fit on its `cells`, 0 elsewhere."""
    out = np.zeros(field.shape)
    todo = list(range(field.shape[-1]))
    while todo:  # the bins with the same cells in one solve
        keep = cells[..., todo[0]]
        same = [b for b in todo if np.array_equal(cells[..., b], keep)]
        todo = [b for b in todo if b not in same]
        a, y = basis[keep], field[keep][:, same]
        coeffs, *_ = np.linalg.lstsq(a, y, rcond=None)
        part = out[keep]
        part[:, same] = y - a @ coeffs
        out[keep] = part
    return out


def fit_distortion_coefficients(table: np.ndarray, fit: str = "fit-v2") -> np.ndarray:
    """Least-squares fit of a (80, 80, 5) distortion table: (5, 12) coefficients for
    ``fit-v1``, (5, 45) for ``fit-v2``.

    This is how the shipped coefficients were made; it is public so that the fit can be
    reproduced (and checked) against any copy of the table.
    """
    fit = _check_fit(fit)
    table = _check_table(np.asarray(table), "table")
    if fit == "fit-v1":
        keep = ~distortion_zero_mask()
        basis = _fit_basis()[keep]  # (n, 12)
        coeffs, *_ = np.linalg.lstsq(basis, table[keep].astype(np.float64), rcond=None)
        return coeffs.T
    basis, cells = _fit_basis(_FIT_V2_TERMS), _fit_cells(fit)
    out = np.empty((_TABLE_BINS, len(_FIT_V2_TERMS)))
    for b in range(_TABLE_BINS):
        keep = cells[..., b]
        out[b], *_ = np.linalg.lstsq(
            basis[keep], table[..., b][keep].astype(np.float64), rcond=None
        )
    return out


def fit_residual_statistics(table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What fit-v2's procedural residual reproduces of a table's residual (the table less
    its fit-v2 fit): the (5,) RMS per bin over the blocks that bin is fitted on, and the
    (5, 5) correlation between the bins over the blocks all bins are fitted on."""
    table = _check_table(np.asarray(table), "table").astype(np.float64)
    coeffs = fit_distortion_coefficients(table, "fit-v2")
    cells = _fit_cells("fit-v2")
    resid = np.where(cells, table - _fit_basis(_FIT_V2_TERMS) @ coeffs.T, 0.0)
    rms = np.sqrt(np.array([np.mean(resid[..., b][cells[..., b]] ** 2) for b in range(5)]))
    common = resid[cells.all(-1)]
    common = common / np.sqrt(np.mean(common**2, axis=0))
    return rms, common.T @ common / len(common)


def _fit_v2_residual(rms: np.ndarray, corr: np.ndarray) -> np.ndarray:
    """(80, 80, 5) float64: fit-v2's procedural residual, the same numbers on every machine.

    White noise from PCG64's raw bits (a stable stream, unlike `Generator`'s distributions)
    through the normal quantile function, a first-order recursive filter along rows, then
    columns (its run-in discarded), the part the fit's basis explains removed per bin, mixed
    so that the bins' second moments over the common blocks are `corr` scaled by `rms` (a
    Cholesky factor after whitening), the basis removed again, and each bin scaled to its RMS.
    """
    basis, cells = _fit_basis(_FIT_V2_TERMS), _fit_cells("fit-v2")
    n = _TABLE_ROWS + _FIT_V2_BURN_IN
    raw = np.random.PCG64(_FIT_V2_SEED).random_raw(_TABLE_BINS * n * n)
    u = ((raw >> np.uint64(11)).astype(np.float64) + 0.5) * 2.0**-53  # in (0, 1)
    z = ndtri(u).reshape(_TABLE_BINS, n, n)
    along_u, along_v = _FIT_V2_FILTER
    for k in range(1, n):
        z[:, :, k] += along_u * z[:, :, k - 1]
    for k in range(1, n):
        z[:, k, :] += along_v * z[:, k - 1, :]
    z = _orthogonal_part(np.moveaxis(z[:, -_TABLE_ROWS:, -_TABLE_COLS:], 0, -1), cells, basis)
    common = z[cells.all(-1)]
    whiten = np.linalg.inv(np.linalg.cholesky(common.T @ common / len(common)))
    mix = np.linalg.cholesky(corr * np.outer(rms, rms)) @ whiten
    resid = _orthogonal_part(z @ mix.T, cells, basis)
    for b in range(_TABLE_BINS):
        resid[..., b] *= rms[b] / np.sqrt(np.mean(resid[..., b][cells[..., b]] ** 2))
    return resid


def _fit_table(fit: str, coeffs: np.ndarray) -> np.ndarray:
    if coeffs.shape != (_TABLE_BINS, len(_FIT_NAMES_TERMS[fit])):
        raise ValueError(
            f"{fit} has {len(_FIT_NAMES_TERMS[fit])} coefficients per bin, (5, "
            f"{len(_FIT_NAMES_TERMS[fit])}) in all; got shape {coeffs.shape}"
        )
    if fit == "fit-v1":
        table = _fit_basis() @ coeffs.T  # (80, 80, 5)
        table[distortion_zero_mask()] = 0.0
        return table.astype(np.float32)
    table = _fit_basis(_FIT_V2_TERMS) @ coeffs.T
    table += _fit_v2_residual(_FIT_V2_RESIDUAL_RMS, _FIT_V2_RESIDUAL_CORR)
    table[..., -1][distortion_unit_mask()] = 1.0
    table[distortion_zero_mask()] = 0.0
    return table.astype(np.float32)


@functools.cache
def _builtin_table(fit: str) -> np.ndarray:
    """The shipped fit's table, made once per process, read-only."""
    coeffs = {"fit-v1": _FIT_COEFFS, "fit-v2": _FIT_V2_COEFFS}[fit]
    table = _fit_table(fit, np.asarray(coeffs, dtype=np.float64))
    table.setflags(write=False)
    return table


def fitted_distortion_table(
    coeffs: np.ndarray | None = None, fit: str = DEFAULT_REDWOOD_FIT
) -> np.ndarray:
    """(80, 80, 5) float32 distortion table of a built-in fit (from the shipped coefficients,
    or from `coeffs`): ``fit-v2`` by default; ``fit-v1`` is the one earlier runs used.

    Why fit-v2: fit-v1 is smooth. It keeps the table's trend but drops its block-to-block
    variation and the sharp edges of its 9 m bin, so the depth error over a wall spreads
    less than with the real table, most at 1 m (where that variation is all the distortion
    there is) and near 9 m. That spread is what a mapper sees, so fit-v2 puts it back: a
    finer fit, which also follows the table block by block more closely; the region where
    the 9 m bin is exactly 1 as a rule (`distortion_unit_mask`); and, for what no compact fit
    captures, a procedural residual (`_fit_v2_residual`): deterministic seeded noise with the
    table residual's RMS per bin, its correlation between bins (which sets the spread between
    the bin centres) and roughly its spatial correlation. The residual is orthogonal to the
    basis on the fitted blocks, so each bin's mean and variance over its blocks are the
    table's. Its values are noise, not the table's: a few hundred numbers define fit-v2, and
    the published table, which hybridnav may not redistribute, cannot be recovered from them.
    fit-v1 stays as it was, so that runs made with it replay bit for bit.
    """
    fit = _check_fit(fit)
    if coeffs is None:
        return _builtin_table(fit).copy()
    return _fit_table(fit, np.asarray(coeffs, dtype=np.float64))


def _check_table(table: np.ndarray, where: str) -> np.ndarray:
    if table.shape == (_TABLE_ROWS, _TABLE_COLS * _TABLE_BINS):
        table = table.reshape(_TABLE_ROWS, _TABLE_COLS, _TABLE_BINS)  # habitat-sim's layout
    if table.shape != (_TABLE_ROWS, _TABLE_COLS, _TABLE_BINS):
        raise ValueError(
            f"{where}: a Redwood distortion table has shape (80, 400) or (80, 80, 5), "
            f"got {table.shape}; use habitat-sim's redwood-depth-dist-model.npy"
        )
    if not np.issubdtype(table.dtype, np.floating) or not np.isfinite(table).all():
        raise ValueError(f"{where}: the distortion table must hold finite floats")
    if (table < 0).any():
        raise ValueError(f"{where}: the distortion table has negative factors")
    return table


def load_distortion_table(path: str | os.PathLike[str]) -> np.ndarray:
    """Read habitat-sim's ``redwood-depth-dist-model.npy`` as a (80, 80, 5) float32 table."""
    p = Path(path).expanduser()
    if not p.is_file():
        raise FileNotFoundError(
            f"Redwood distortion table not found at {p} (from table_path or "
            f"{TABLE_ENV_VAR}); it ships with habitat-sim as src_python/habitat_sim/sensors/"
            "noise_models/data/redwood-depth-dist-model.npy, or leave both unset to use the "
            "built-in fit"
        )
    try:
        table = np.load(p, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise ValueError(f"{p}: not a NumPy .npy array ({exc})") from exc
    return _check_table(table, str(p)).astype(np.float32)


# -- depth noise models -----------------------------------------------------------------------
@runtime_checkable
class DepthNoise(Protocol):
    """A depth noise model: float32 metres (H, W), 0 = no return, in; the same shape out.

    ``out=`` (a float32 (H, W) array, not the input) receives the result instead of a new
    array; ``normalise_to=(lo, hi)`` returns ``min((clip(x, lo, hi) - lo) / (hi - lo), 1)``
    instead of metres x, as the env's ``depth`` sensor reports it, without extra passes.
    """

    name: str

    def __call__(
        self,
        depth: np.ndarray,
        rng: np.random.Generator,
        out: np.ndarray | None = None,
        normalise_to: tuple[float, float] | None = None,
    ) -> np.ndarray: ...


def _check_depth(depth: np.ndarray, what: str = "depth") -> np.ndarray:
    """float32 (H, W) metres, or a ValueError that says what is wrong with the image."""
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"{what} image must be (H, W), got shape {depth.shape}")
    if depth.dtype.kind != "f":
        raise ValueError(
            f"{what} image must be float metres, got dtype {depth.dtype} "
            "(convert millimetre images with depth / 1000)"
        )
    if depth.size == 0:
        raise ValueError(f"{what} image is empty")
    lowest = float(np.minimum.reduce(depth, axis=None))
    if math.isnan(lowest):
        raise ValueError(
            f"{what} image contains NaN: the renderer or a previous stage produced invalid "
            "depth; use 0 for 'no return'"
        )
    if lowest < 0:
        raise ValueError(f"{what} image contains negative depth ({lowest:g} m)")
    return depth if depth.dtype == np.float32 else depth.astype(np.float32)


def _checked_contiguous(
    depth: np.ndarray, what: str = "depth", copy: bool = False, buf: np.ndarray | None = None
) -> tuple[np.ndarray, bool]:
    """`_check_depth`, C-contiguous: (image, whether it is a copy). A strided image (the
    renderer's depth is a view of a two-channel buffer) is copied first, into `buf` where
    given: copying and checking the copy is faster than checking the view, and every
    later pass over it is faster too."""
    a = np.asarray(depth)
    if a.ndim == 2 and a.size and a.dtype.kind == "f" and (copy or not a.flags.c_contiguous):
        if buf is not None and buf.shape == a.shape:
            np.copyto(buf, a, casting="unsafe")
            a = buf
        else:
            a = np.array(a, dtype=np.float32, order="C")
        return _check_depth(a, what), True
    return _check_depth(a, what), False


def _check_out(out: np.ndarray | None, depth: np.ndarray) -> np.ndarray:
    """The caller's output buffer, checked; a new array when None."""
    if out is None:
        return np.empty(depth.shape, np.float32)
    if (
        not isinstance(out, np.ndarray)
        or out.dtype != np.float32
        or out.shape != depth.shape
        or not out.flags.c_contiguous
        or not out.flags.writeable
    ):
        raise ValueError(
            f"out must be a writeable C-contiguous float32 array of the depth's shape "
            f"{depth.shape}, got {getattr(out, 'dtype', type(out).__name__)} "
            f"{getattr(out, 'shape', '')}"
        )
    if np.may_share_memory(out, depth):
        raise ValueError("out must not overlap the input depth image; pass another buffer")
    return out


_RANGES: dict = {}


def _check_range(normalise_to: tuple[float, float]) -> tuple[np.float32, np.float32, np.float32]:
    """(lo, hi, 1 / (hi - lo)) as float32, the env's normalisation constants (remembered:
    the env asks the same each frame)."""
    try:
        return _RANGES[normalise_to]
    except (KeyError, TypeError):  # new, or unhashable
        pass
    try:
        lo, hi = (float(v) for v in normalise_to)
    except (TypeError, ValueError):
        raise ValueError(
            f"normalise_to must be a (min_depth, max_depth) pair, got {normalise_to!r}"
        ) from None
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise ValueError(f"normalise_to needs finite min < max metres, got {normalise_to!r}")
    out = np.float32(lo), np.float32(hi), np.float32(1.0 / (hi - lo))
    if isinstance(normalise_to, tuple) and len(_RANGES) < 64:
        _RANGES[normalise_to] = out
    return out


def _normalise(x: np.ndarray, lo: np.float32, hi: np.float32, scale: np.float32,
               clip_hi: bool = True) -> np.ndarray:  # fmt: skip
    """In place: ``min((clip(x, lo, hi) - lo) * scale, 1)``. With lo = 0 and x >= 0 the clip
    is a minimum and the subtraction a no-op (bit for bit), and `clip_hi` = False says x is
    already <= hi (Redwood+ output with T = hi)."""
    if lo == 0:
        if clip_hi:
            np.minimum(x, hi, out=x)
    else:
        np.clip(x, lo, hi, out=x)
        np.subtract(x, lo, out=x)
    np.multiply(x, scale, out=x)
    return np.minimum(x, np.float32(1.0), out=x)


class NoDepthNoise:
    """``none``: the depth as rendered (a float32 copy), checked like the noisy models."""

    name = "none"

    def __call__(
        self,
        depth: np.ndarray,
        rng: np.random.Generator,
        out: np.ndarray | None = None,
        normalise_to: tuple[float, float] | None = None,
    ) -> np.ndarray:
        depth = _check_depth(depth)
        norm = None if normalise_to is None else _check_range(normalise_to)
        res = _check_out(out, depth)
        np.copyto(res, depth)
        return res if norm is None else _normalise(res, *norm)

    def __repr__(self) -> str:
        return "NoDepthNoise()"


# Per-process sharing. Several envs in one process (a worker's block) step in turns, and
# each model's tables and work buffers (~1.5 MB at 160x120) then fell out of the core's
# L2 cache between its frames: the same frames cost more stepped round-robin over several
# envs than env by env. One copy of the read-only tables per table and multiplier and one
# set of work buffers per (thread, image size) remove most of that. The buffers only live
# during a call, so sharing them between the instances of one thread is safe.
_SHARED_TABLES: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}  # padded table, deltas
_SHARED_NORMALS: dict[float, np.ndarray] = {}  # scaled normal quantiles, per noise scale
_SHARED_MAX = 16  # distinct tables or multipliers kept; more get copies of their own
_THREAD_BUFFERS = threading.local()


def _remember(cache: dict, key: object, value: object) -> object:
    if len(cache) < _SHARED_MAX:
        cache[key] = value
    return value


def _thread_cache(name: str) -> dict:
    """This thread's dict `name` of shared work buffers."""
    cache = getattr(_THREAD_BUFFERS, name, None)
    if cache is None:
        cache = {}
        setattr(_THREAD_BUFFERS, name, cache)
    return cache


class _ShapeGrids:
    """Per-image-size lookup grids, computed once per (H, W) and reused for every frame
    (shared by the thread's RedwoodNoise instances: `_thread_cache`)."""

    def __init__(self, h: int, w: int, table_width: int) -> None:
        ys = np.arange(h)
        xs = np.arange(w)
        # Jittered pixel -> block row / column of the 640x480 table (Habitat's remapping),
        # as an offset into the flat padded table.
        ymax, xmax = max(h - 1, 1), max(w - 1, 1)
        big_y = (ys / ymax * (_TABLE_IMAGE_H - 1) + 0.5).astype(np.intp)
        big_x = (xs / xmax * (_TABLE_IMAGE_W - 1) + 0.5).astype(np.intp)
        block_y = np.minimum(big_y // _BLOCK_H, _TABLE_ROWS - 1)
        block_x = np.minimum(big_x // _BLOCK_W, _TABLE_COLS - 1)
        row_cell = block_y * (_TABLE_COLS * table_width)
        col_cell = block_x * table_width
        # Snapped source pixel: flat row offset and column.
        row_src = (ys - ys % 2) * w
        col_src = xs - xs % 2
        # Source index and cell packed into one int64 (src << 32 | cell), as sums of a row
        # part and a column part: a jittered pixel changes one part, in one array.
        self.row_packed = (row_src << 32) + row_cell
        self.col_packed = (col_src << 32) + col_cell
        self.packed0 = (self.row_packed[:, None] + self.col_packed[None, :]).ravel()
        n = h * w
        self.image = np.empty((h, w), np.float32)  # a strided input, copied
        self.packed = np.empty(n, np.int64)
        self.src = np.empty(n, np.intp)
        self.cell = np.empty(n, np.intp)
        self.k = np.empty(n, np.intp)
        self.d, self.t, self.a, self.lo, self.hi = np.empty((5, n), np.float32)
        self.bad = np.empty(n, bool)
        self.tmp = np.empty(n, bool)
        self.u16 = np.empty(n, np.intp)  # normal-quantile draws as take() indices


class _JitterSampler:
    """Integer pixel offsets ``floor(0.25·m·N(0,1) + 0.5)``, sampled sparsely.

    With m = 1 only ~4.6 % of pixels move, so the offsets are drawn as a Bernoulli process
    (geometric gaps between moved pixels) and the nonzero values from their exact discrete
    distribution: the same distribution as one normal per pixel, at a fraction of the cost.
    """

    def __init__(self, multiplier: float) -> None:
        sigma = _JITTER_SIGMA_PX * multiplier
        self.p_move = 0.0
        if sigma <= 0:
            return
        kmax = int(np.ceil(8.0 * sigma + 1.0))
        k = np.arange(1, kmax + 1)
        # P(offset = +k) = P(k - 0.5 <= sigma·n < k + 0.5), the same for -k.
        pk = ndtr((k + 0.5) / sigma) - ndtr((k - 0.5) / sigma)
        self.p_move = float(2.0 * ndtr(-0.5 / sigma))
        self.values = k
        self.cdf = np.cumsum(pk) / pk.sum()

    def _size(self, n: int) -> int:
        """Gaps drawn at once for n slots: the mean number of moves + 6 sigma."""
        mean = n * self.p_move
        return int(mean + 6.0 * math.sqrt(mean) + 16)

    def sample(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(positions, offsets) of the moved pixels among n, positions increasing."""
        if self.p_move == 0.0:
            return np.empty(0, np.intp), np.empty(0, np.intp)
        kernel = _kernel()
        if self.p_move >= 0.3:  # dense is cheaper than gaps
            pos = np.flatnonzero(rng.random(n, dtype=np.float32) < self.p_move)
        elif kernel is not None:  # the same draws, the same positions, faster
            gaps = rng.geometric(self.p_move, self._size(n))
            pos = kernel.jitter_positions(gaps, n)
            while pos is None:  # almost never: 6 sigma of gaps were not enough
                gaps = np.concatenate([gaps, rng.geometric(self.p_move, self._size(n))])
                pos = kernel.jitter_positions(gaps, n)
        else:
            size = self._size(n)
            pos = np.cumsum(rng.geometric(self.p_move, size))
            while pos[-1] < n:  # almost never: 6 sigma of gaps were not enough
                more = np.cumsum(rng.geometric(self.p_move, size))
                more += pos[-1]
                pos = np.concatenate([pos, more])
            pos -= 1
            pos = pos[: np.searchsorted(pos, n)]  # increasing: the moves among the n slots
        u = rng.random((2, pos.size))
        if kernel is not None:
            return pos, kernel.jitter_offsets(u, self.cdf)
        # values are 1..kmax, so the magnitude is the cdf bin + 1.
        mag = np.searchsorted(self.cdf, u[0])
        np.minimum(mag, self.values.size - 1, out=mag)
        mag += 1
        np.negative(mag, out=mag, where=u[1] < 0.5)
        return pos, mag


# Standard normal deviates as 2**16 equiprobable quantiles: drawing one is a uint16 and a
# lookup, much cheaper than `standard_normal`. After rounding to 1/8 disparity the outcome
# probabilities differ from an exact normal's by < 2e-5 (tails cut at 4.3 sigma).
_NORMAL_QUANTILES = ndtri((np.arange(2**16) + 0.5) / 2**16).astype(np.float32)


def _uint16_draws(n: int, rng: np.random.Generator) -> np.ndarray:
    """``rng.integers(0, 2**16, n, dtype=np.uint16)``, bit for bit and leaving the generator
    in the same state, at a fraction of the cost where that is sure: numpy draws full-range
    uint16 from 32-bit halves of PCG64's 64-bit outputs, low half and low 16 bits first, i.e.
    the little-endian uint16 view of the raw outputs, when no half output is buffered."""
    bg = rng.bit_generator
    if (
        n % 4 == 0
        and type(bg) is np.random.PCG64
        and sys.byteorder == "little"
        and not bg.state["has_uint32"]
    ):
        return bg.random_raw(n // 4).view(np.uint16)
    return rng.integers(0, 2**16, n, dtype=np.uint16)


def _import_kernels():
    """`hybridnav.sim.kernels`, or None (with a warning if numba is there but fails, e.g. no
    writable cache folder), so that the NumPy paths run instead."""
    try:
        from hybridnav.sim import kernels
    except ImportError:  # pragma: no cover - numba is a dependency
        return None
    except Exception as e:  # pragma: no cover - depends on the machine
        warnings.warn(f"numba kernels unavailable ({e}); using the NumPy paths", stacklevel=2)
        return None
    return kernels


_NO_DRAWS = np.zeros(1, np.uint16)
_KERNEL: object = None  # the kernels module once imported; False where numba is missing


def _kernel():
    """The compiled loops (the `hybridnav.sim.kernels` module), or None without numba.

    Imported on the first noisy frame, not with this module: numba is slow to import,
    which env workers that use no depth noise need not pay. ``HYBRIDNAV_NUMPY_NOISE=1``
    keeps the NumPy path (the reference the tests compare the kernel with)."""
    global _KERNEL
    if _KERNEL is None:
        _KERNEL = False
        if os.environ.get("HYBRIDNAV_NUMPY_NOISE", "") in ("", "0"):
            kernels = _import_kernels()
            if kernels is not None:
                _KERNEL = kernels
    return _KERNEL or None


class RedwoodNoise:
    """Habitat's Redwood depth noise; ``truncate=True`` is Redwood+ (depth ≥ T becomes T).

    multiplier scales the pixel jitter and the disparity noise (0: distortion and
    quantisation only, deterministic). max_depth is the threshold T (Habitat: 10 m).
    The distortion table is habitat-sim's file at table_path, else at
    ``$HYBRIDNAV_REDWOOD_TABLE``, else the built-in fit named by `table`: ``"fit-v2"`` (the
    default) or ``"fit-v1"``, the fit that runs made before fit-v2 used
    (`fitted_distortion_table` says why fit-v2). A real table wins over a fit name, so the
    variable also replaces the fit of an env's config. `fit` is the fit used (None with a
    file) and `table_path` the file. The per-image-size grids and work buffers are shared by the
    instances of one thread, and the tables by those of one process (see `_SHARED_TABLES`),
    so many envs in one process cost the cache one copy; an instance may be used from any
    thread.
    """

    def __init__(
        self,
        multiplier: float = 1.0,
        max_depth: float = 10.0,
        truncate: bool = False,
        table_path: str | os.PathLike[str] | None = None,
        *,
        table: str | None = None,
    ) -> None:
        fit = _check_fit(DEFAULT_REDWOOD_FIT if table is None else table)
        if not np.isfinite(multiplier) or multiplier < 0:
            raise ValueError(f"noise multiplier must be a finite number ≥ 0, got {multiplier}")
        if not np.isfinite(max_depth) or max_depth <= 0:
            raise ValueError(f"max_depth (the threshold T) must be > 0 metres, got {max_depth}")
        self.multiplier = float(multiplier)
        self.max_depth = float(max_depth)
        self.truncate = bool(truncate)
        self.name = "redwood+" if truncate else "redwood"
        if table_path is None and os.environ.get(TABLE_ENV_VAR):
            table_path = os.environ[TABLE_ENV_VAR]
        self.table_path = None if table_path is None else str(table_path)
        self.fit = fit if table_path is None else None
        self.table = (
            fitted_distortion_table(fit=fit)
            if table_path is None
            else load_distortion_table(table_path)
        )
        # Flat table padded so that Habitat's bins (clamp(i2 - 1), min(i2, 4)) are entries
        # (i2, i2 + 1) of a cell, for every i2 = int((d + 1) / 2) in 0..5.
        flat = self.table.reshape(-1, _TABLE_BINS)
        padded = np.concatenate([flat[:, :1], flat, flat[:, -1:]], axis=1)
        self._width = padded.shape[1]  # 7
        self._padded = np.ascontiguousarray(padded, dtype=np.float32).ravel()
        self._jitter = _JitterSampler(self.multiplier)
        self._disp_sigma = np.float32(_SUBPIXEL * _DISPARITY_SIGMA * self.multiplier)
        self._derive()

    def _derive(self) -> None:
        """Tables derived from the padded table and the multiplier (not pickled), shared
        with every instance of this process with the same table or multiplier."""
        key = hashlib.blake2b(self._padded.tobytes(), digest_size=16).digest()
        tables = _SHARED_TABLES.get(key)
        if tables is None:
            # hi - lo of each bin pair, so a frame gathers twice, not three times (the same
            # float32 subtraction per pixel would give the same bits).
            delta = np.append(np.diff(self._padded), np.float32(0.0)).astype(np.float32)
            tables = _remember(_SHARED_TABLES, key, (self._padded, delta))
        self._padded, self._delta = tables
        sigma = float(self._disp_sigma)
        normal = _SHARED_NORMALS.get(sigma)
        if normal is None:  # the quantiles times the noise scale (the bits of scaling per pixel)
            normal = _remember(_SHARED_NORMALS, sigma, _NORMAL_QUANTILES * self._disp_sigma)
        self._scaled_normal = normal
        self._consts: dict = {}  # the kernel's float32 constants, per normalisation

    def _kernel_consts(self, norm: tuple | None) -> np.ndarray:
        c = self._consts.get(norm)
        if c is None:
            lo, hi, scale = norm if norm is not None else (0.0, 0.0, 0.0)
            c = self._consts[norm] = np.array(
                [0.5, 5.0, _SUBPIXEL * _DISPARITY_BASELINE, 1e-5, 0.5, self.max_depth,
                 lo, hi, scale, 1.0],
                np.float32,
            )  # fmt: skip
        return c

    def _norm_mode(self, norm: tuple | None) -> int:
        """How the kernel normalises, as `_normalise` would: 0 not at all (metres), 1 and
        2 with lo = 0 (1: with the clip at hi), 3 with the clip to [lo, hi]."""
        if norm is None:
            return 0
        if norm[0] != 0:
            return 3
        return 2 if self.truncate and np.float32(self.max_depth) <= norm[1] else 1

    def __repr__(self) -> str:
        source = self.table_path or self.fit
        return (
            f"RedwoodNoise(multiplier={self.multiplier}, max_depth={self.max_depth}, "
            f"truncate={self.truncate}, table={source!r})"
        )

    def __getstate__(self) -> dict:
        # The per-size grids are a cache (megabytes) and the derived tables 400 KB: rebuild
        # them in the receiving process.
        state = dict(self.__dict__)
        del state["_delta"], state["_scaled_normal"], state["_consts"]
        return state

    def __setstate__(self, state: dict) -> None:
        # a model pickled before fit-v2 holds fit-v1's table (and no `fit`)
        state.setdefault("fit", None if state.get("table_path") else "fit-v1")
        self.__dict__.update(state)
        self._derive()

    def _grids_for(self, h: int, w: int) -> _ShapeGrids:
        cache = _thread_cache("redwood_grids")
        grids = cache.get((h, w, self._width))
        if grids is None:
            grids = cache[(h, w, self._width)] = _ShapeGrids(h, w, self._width)
        return grids

    def __call__(
        self,
        depth: np.ndarray,
        rng: np.random.Generator,
        out: np.ndarray | None = None,
        normalise_to: tuple[float, float] | None = None,
    ) -> np.ndarray:
        shape = np.shape(depth)
        g = self._grids_for(*shape) if len(shape) == 2 and 0 not in shape else None
        depth, _ = _checked_contiguous(depth, buf=None if g is None else g.image)
        norm = None if normalise_to is None else _check_range(normalise_to)
        result = _check_out(out, depth)
        res = result.reshape(-1)
        h, w = depth.shape
        n = h * w
        t_max = np.float32(self.max_depth)
        # Every intermediate goes into the per-size work buffers: fresh 256 KB arrays would
        # cost a page fault per 4 KB and double the time of a frame. Gathers use
        # mode="wrap": the indices are in range by construction, and "raise" would buffer.
        src, cell, d, t, a, k = g.src, g.cell, g.d, g.t, g.a, g.k
        lo, hi, bad, tmp = g.lo, g.hi, g.bad, g.tmp

        # 1-2. jitter, snap, and the table cell of the (unsnapped) jittered pixel. Source
        # index and cell are sums of a row part and a column part, so a pixel moved along
        # y gets its row part replaced and one moved along x its column part.
        pos, off = self._jitter.sample(2 * n, rng)  # slots [0, n): y, [n, 2n): x
        kernel = _kernel()
        if kernel is not None:  # the same steps and draws, one compiled pass (same bits)
            noisy = self.multiplier > 0
            u16 = _uint16_draws(n, rng) if noisy else _NO_DRAWS
            kernel.redwood_pixels(
                depth.reshape(-1), w, h, g.packed0, g.row_packed, g.col_packed, pos, off,
                u16, noisy, self._padded, self._delta, self._scaled_normal,
                self._kernel_consts(norm), self.truncate, self._norm_mode(norm),
                g.packed, k, d, a, lo, hi, t, res,
            )  # fmt: skip
            return result
        packed = g.packed
        np.copyto(packed, g.packed0)
        split = np.searchsorted(pos, n)
        py, px = pos[:split], pos[split:]
        if pos.size:
            px -= n
            y0 = py // w
            x0 = px % w
            y1 = y0 + off[:split]
            np.clip(y1, 0, h - 1, out=y1)
            x1 = x0 + off[split:]
            np.clip(x1, 0, w - 1, out=x1)
            rows, cols = g.row_packed, g.col_packed
            packed[py] += rows[y1] - rows[y0]
            packed[px] += cols[x1] - cols[x0]
        np.bitwise_and(packed, 0xFFFFFFFF, out=cell)
        flat = depth.reshape(-1)
        if h % 2 == 0 and w % 2 == 0:
            # Unmoved pixels read their snapped pixel: a broadcast copy of the even rows and
            # columns, then the moved ones gather from their (packed) source index.
            d2, even = d.reshape(h, w), depth[::2, ::2]
            d2[::2, ::2] = even
            d2[::2, 1::2] = even
            d2[1::2] = d2[::2]
            for moved in (py, px):
                if moved.size:
                    d[moved] = flat.take(packed[moved] >> 32, mode="wrap")
        else:
            np.right_shift(packed, 32, out=src)
            np.take(flat, src, out=d, mode="wrap")

        # 4. distortion factor f, interpolated between the bins around d: with
        # t = (d + 1) / 2, Habitat's bins are entries floor(t), floor(t) + 1 of the padded
        # cell and the weight is frac(t) (t > 0, so the integer cast is the floor).
        np.multiply(d, np.float32(0.5), out=t)
        np.add(t, np.float32(0.5), out=t)
        np.minimum(t, np.float32(5.0), out=t)
        np.floor(t, out=a)
        np.copyto(k, a, casting="unsafe")
        k += cell
        np.subtract(t, a, out=a)
        np.take(self._padded, k, out=lo, mode="wrap")
        np.take(self._delta, k, out=hi, mode="wrap")
        np.multiply(hi, a, out=hi)
        f = np.add(hi, lo, out=lo)

        # 5. disparity in 1/8 units, 8·35.130 / (d / f), noise, quantisation.
        disp = t  # reuse
        with np.errstate(divide="ignore", invalid="ignore"):
            np.multiply(f, np.float32(_SUBPIXEL * _DISPARITY_BASELINE), out=disp)
            np.divide(disp, d, out=disp)
        if self.multiplier > 0:
            np.copyto(g.u16, _uint16_draws(n, rng))
            np.take(self._scaled_normal, g.u16, out=hi, mode="wrap")
            np.add(disp, hi, out=disp)
        q = np.rint(disp, out=disp)
        # 3. no return where the table has no data or q <= 0 (NaN q, from 0/0, only occurs
        # where f = 0), and at or beyond T, unless Redwood+ truncates. A 0 (no return) on
        # input gives q = inf and so 0 by itself.
        np.less(f, np.float32(1e-5), out=bad)
        np.less_equal(q, np.float32(0.5), out=tmp)
        bad |= tmp
        np.greater_equal(d, t_max, out=tmp)  # far
        if not self.truncate:
            bad |= tmp
        np.copyto(q, np.float32(np.inf), where=bad)
        np.divide(np.float32(_SUBPIXEL * _DISPARITY_BASELINE), q, out=res)
        if self.truncate:
            np.minimum(res, t_max, out=res)
            np.copyto(res, t_max, where=tmp)
        if norm is not None:
            # Redwood+ output is <= T: with T = hi the normalisation's clip at hi is a no-op.
            _normalise(res, *norm, clip_hi=not (self.truncate and t_max <= norm[1]))
        return result


def make_depth_noise(
    name: str,
    multiplier: float = 1.0,
    max_depth: float = 10.0,
    table_path: str | os.PathLike[str] | None = None,
    *,
    table: str | None = None,
) -> DepthNoise:
    """The depth noise model called `name`: one of ``none``, ``redwood``, ``redwood+``;
    `table_path` and `table` (a built-in fit, ``fit-v2`` by default) as `RedwoodNoise`'s."""
    key = str(name).strip().lower()
    if table is not None:
        _check_fit(table)  # a misspelt fit is an error with every model
    if key == "none":
        return NoDepthNoise()
    if key in ("redwood", "redwood+"):
        return RedwoodNoise(
            multiplier=multiplier,
            max_depth=max_depth,
            truncate=key == "redwood+",
            table_path=table_path,
            table=table,
        )
    raise ValueError(
        f"unknown depth noise {name!r}; choose one of " + ", ".join(map(repr, DEPTH_NOISE_NAMES))
    )


# -- materials --------------------------------------------------------------------------------
_GLOSSY = int(Material.GLOSSY)
_GLOSSY_ALPHA = 254  # the renderer's "sensor" alpha of a glossy surface (render.GLOSSY_ALPHA)
# Incidence from the floor's normal over which a glossy floor's return fades out, degrees: the
# projector's light is reflected away from the sensor at grazing incidence, not near the normal.
GLOSSY_ANGLES = (60.0, 80.0)
_RAY_NORMS: dict = {}


def _ray_norms(camera, shape: tuple[int, ...]) -> np.ndarray:
    """(H*W,) float64 length of each pixel's ray with unit optical-axis component, so that
    depth x this is the range. `camera` is a `hybridnav.sim.render.CameraSpec`."""
    if camera is None or not hasattr(camera, "pixel_rays"):
        raise ValueError(
            "glossy_dropout needs the camera (a CameraSpec: the incidence on the floor follows "
            f"from the range and the camera's height), got {camera!r}"
        )
    if (camera.height, camera.width) != tuple(shape):
        raise ValueError(
            f"the camera is {camera.width}x{camera.height} but the depth image is "
            f"{shape[1]}x{shape[0]}"
        )
    norms = _RAY_NORMS.get(camera)
    if norms is None:
        norms = np.linalg.norm(camera.pixel_rays(), axis=-1).reshape(-1)
        if len(_RAY_NORMS) < 16:
            _RAY_NORMS[camera] = norms
    return norms


def _drop_glossy(flat: np.ndarray, idx: np.ndarray, norms: np.ndarray, height: float,
                 p: float, rng: np.random.Generator) -> None:  # fmt: skip
    """Zero glossy floor pixels `idx` of `flat` (their depth) with probability p times a
    smoothstep of the incidence over `GLOSSY_ANGLES`: on a floor `height` below the camera
    the incidence's cosine is height / range. One draw per pixel beyond the first angle,
    in pixel order; nearer pixels never drop and draw nothing."""
    r = flat[idx] * norms[idx]
    far = np.flatnonzero(r * math.cos(math.radians(GLOSSY_ANGLES[0])) > height)
    if not far.size:
        return
    angle = np.degrees(np.arccos(np.minimum(height / r[far], 1.0)))
    a0, a1 = GLOSSY_ANGLES
    t = np.clip((angle - a0) / (a1 - a0), 0.0, 1.0)
    prob = p * t * t * (3.0 - 2.0 * t)
    flat[idx[far[rng.random(far.size) < prob]]] = 0.0


def apply_materials(
    depth: np.ndarray,
    depth_opaque: np.ndarray | None,
    material: np.ndarray,
    rng: np.random.Generator,
    dark_dropout: float = 0.5,
    glass_dropout: float = 0.0,
    copy: bool = True,
    glossy_dropout: float = 0.0,
    camera: object | None = None,
) -> np.ndarray:
    """What an IR depth sensor sees of the materials, before any noise model.

    Glass pixels return the depth of what lies behind the pane (`depth_opaque`), or 0
    ("nothing", e.g. a reflection lost) with probability `glass_dropout`; dark pixels drop
    out to 0 with probability `dark_dropout`; glossy floor pixels drop out with probability
    `glossy_dropout` times a smoothstep of the incidence over `GLOSSY_ANGLES` (a polished
    floor mirrors the projector's light away at grazing incidence), which needs the
    `camera` (`hybridnav.sim.render.CameraSpec`: its intrinsics and `sensor_height` above
    the floor). Other pixels are unchanged (a mirror's pixels return the depth along the
    optical path, which the renderer already gives). Random draws: glass, then dark, then
    glossy, only where there are such pixels. Returns a new float32 array; the inputs (the
    ground truth) are left alone. With ``copy=False`` a frame with nothing to do returns
    `depth` itself (checked, as float32), which saves a copy when the result only feeds a
    noise model. Apply it before the noise model, ``noise(apply_materials(...), rng)``, in
    every setting, ``none`` included.
    """
    depth, copied = _checked_contiguous(depth)
    material = np.asarray(material)
    if material.shape != depth.shape:
        raise ValueError(
            f"material image shape {material.shape} differs from depth shape {depth.shape}"
        )
    for label, p in (("dark_dropout", dark_dropout), ("glass_dropout", glass_dropout),
                     ("glossy_dropout", glossy_dropout)):  # fmt: skip
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"{label} is a probability in [0, 1], got {p}")
    norms = _ray_norms(camera, depth.shape) if glossy_dropout > 0 else None
    # The renderer's material image is a strided view: comparing a contiguous copy of it
    # is faster than comparing the view twice.
    material = np.ascontiguousarray(material)
    glass = np.flatnonzero(material == _GLASS)
    dark = np.flatnonzero(material == _DARK) if dark_dropout > 0 else glass[:0]
    glossy = np.flatnonzero(material == _GLOSSY) if norms is not None else glass[:0]
    if not glass.size and not dark.size and not glossy.size:  # nothing to do, no draws
        return depth.copy() if copy and not copied else depth
    out = depth if copied else depth.copy()
    flat = out.reshape(-1)
    if glass.size:
        if depth_opaque is None:
            raise ValueError(
                "the material image has glass but depth_opaque is None; render with "
                "outputs including 'depth_opaque'"
            )
        opaque, _ = _checked_contiguous(depth_opaque, "depth_opaque")
        if opaque.shape != depth.shape:
            raise ValueError(
                f"depth_opaque shape {opaque.shape} differs from depth shape {depth.shape}"
            )
        flat[glass] = opaque.reshape(-1)[glass]
        if glass_dropout > 0:
            flat[glass[rng.random(glass.size) < glass_dropout]] = 0.0
    if dark.size:
        flat[dark[rng.random(dark.size) < dark_dropout]] = 0.0
    if glossy.size:
        _drop_glossy(flat, glossy, norms, float(camera.sensor_height), glossy_dropout, rng)
    return out


class SensorMaterials:
    """`apply_materials` for the renderer's ``"sensor"`` output: the same numbers and the same
    random draws, from the (H, W) opaque depth negated on dark surfaces and the colour's
    alpha, which marks glass in front (neither 0 nor 255 nor 254) and glossy surfaces (254)
    (`hybridnav.sim.render.Frame.sensor` and ``sensor_alpha``), instead of depth +
    depth_opaque + material.

    Why: the env then renders one R32F depth target instead of RG32F + the ids target and
    reads back one float image beside the colour it reads anyway, and the split is one
    compiled pass. The result is a work buffer shared by this thread's instances (one
    copy in the cache however many envs a process steps), overwritten by the next call of
    any of them: use it (or copy it) at once. Depth is not checked here; the noise model
    that follows checks it (NaN stays NaN). `glossy_dropout` > 0 needs the `camera`, as
    `apply_materials` does.
    """

    def __init__(self, dark_dropout: float = 0.5, glass_dropout: float = 0.0,
                 glossy_dropout: float = 0.0, camera: object | None = None) -> None:  # fmt: skip
        for label, p in (("dark_dropout", dark_dropout), ("glass_dropout", glass_dropout),
                         ("glossy_dropout", glossy_dropout)):  # fmt: skip
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{label} is a probability in [0, 1], got {p}")
        self.dark_dropout = float(dark_dropout)
        self.glass_dropout = float(glass_dropout)
        self.glossy_dropout = float(glossy_dropout)
        self.camera = camera
        if self.glossy_dropout > 0:  # checked now, not on the first frame
            _ray_norms(camera, (camera.height, camera.width) if camera is not None else ())

    def __call__(
        self, sensor: np.ndarray, alpha: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        if not (
            isinstance(sensor, np.ndarray)
            and sensor.ndim == 2
            and sensor.dtype == np.float32
            and sensor.flags.c_contiguous
        ):
            raise ValueError(
                "sensor must be the renderer's C-contiguous (H, W) float32 'sensor' image, "
                f"got {getattr(sensor, 'dtype', type(sensor).__name__)} {np.shape(sensor)}"
            )
        if not (
            isinstance(alpha, np.ndarray)
            and alpha.shape == sensor.shape
            and alpha.dtype == np.uint8
        ):
            raise ValueError(
                f"alpha must be the renderer's (H, W) = {sensor.shape} uint8 sensor_alpha, got "
                f"{getattr(alpha, 'dtype', type(alpha).__name__)} {np.shape(alpha)}"
            )
        h, w = sensor.shape
        cache = _thread_cache("sensor_buffers")
        bufs = cache.get((h, w))
        if bufs is None:
            bufs = cache[(h, w)] = (
                np.empty((h, w), np.float32),
                np.empty(h * w, np.intp),
                np.empty(h * w, np.intp),
                np.empty(h * w, np.intp),
            )
        out, glass_buf, dark_buf, glossy_buf = bufs
        flat = out.reshape(-1)
        kernel = _kernel()
        if kernel is not None and self.glossy_dropout > 0:
            ng, nd, nl = kernel.sensor_split_glossy(sensor, alpha, flat, glass_buf, dark_buf,
                                                    glossy_buf)  # fmt: skip
            glass, dark, glossy = glass_buf[:ng], dark_buf[:nd], glossy_buf[:nl]
        elif kernel is not None:
            ng, nd = kernel.sensor_split(sensor, alpha, flat, glass_buf, dark_buf)
            glass, dark, glossy = glass_buf[:ng], dark_buf[:nd], glass_buf[:0]
        else:
            np.abs(sensor, out=out)
            in_front = (alpha != 0) & (alpha < _GLOSSY_ALPHA)
            glass = np.flatnonzero(in_front)
            dark = np.flatnonzero(~in_front & (sensor < 0))
            glossy = glass[:0]
            if self.glossy_dropout > 0:
                glossy = np.flatnonzero(alpha == _GLOSSY_ALPHA)
        if self.dark_dropout == 0:
            dark = dark[:0]
        # the draws of apply_materials, in its order
        for idx, p in ((glass, self.glass_dropout), (dark, self.dark_dropout)):
            if idx.size and p > 0:
                u = rng.random(idx.size)
                if kernel is not None:
                    kernel.drop_out(flat, idx, u, p)
                else:
                    flat[idx[u < p]] = 0.0
        if glossy.size and self.glossy_dropout > 0:
            camera = self.camera
            norms = _ray_norms(camera, sensor.shape)
            _drop_glossy(flat, glossy, norms, float(camera.sensor_height), self.glossy_dropout,
                         rng)  # fmt: skip
        return out
