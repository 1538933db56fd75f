"""Depth noise models and material effects: the fit of the published Redwood table, the
model against a scalar re-statement of Habitat's algorithm, the statistics of jitter and
quantisation, zeroing vs truncation, determinism, materials on real renders, bad input."""

from __future__ import annotations

import math
import pickle
from pathlib import Path

import numpy as np
import pytest
from scipy.special import ndtr

from hybridnav.scenes.primitives import box_room
from hybridnav.scenes.scene import Material, SceneMeta, SemanticClass
from hybridnav.sim.noise import (
    DEFAULT_REDWOOD_FIT,
    DEPTH_NOISE_NAMES,
    REDWOOD_FITS,
    TABLE_ENV_VAR,
    DepthNoise,
    NoDepthNoise,
    RedwoodNoise,
    apply_materials,
    distortion_unit_mask,
    distortion_zero_mask,
    fit_distortion_coefficients,
    fit_residual_statistics,
    fitted_distortion_table,
    load_distortion_table,
    make_depth_noise,
)
from hybridnav.sim.render import CameraSpec, Renderer, RendererUnavailable

SHARED_TABLE = Path(__file__).resolve().parents[2] / "shared/data/redwood-depth-dist-model.npy"
K = 8.0 * 35.130  # depth · disparity in 1/8 units


@pytest.fixture(scope="module")
def published() -> np.ndarray:
    if not SHARED_TABLE.is_file():
        pytest.skip(f"the published Redwood table is not at {SHARED_TABLE} (../shared/data)")
    return load_distortion_table(SHARED_TABLE)


def wall(depth: float, shape: tuple[int, int] = (256, 256)) -> np.ndarray:
    """A fronto-parallel wall: depth along the optical axis is the same at every pixel."""
    return np.full(shape, depth, np.float32)


def table_blocks(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Block row / column of the 640x480 table for each pixel row / column (no jitter)."""
    by = (np.arange(h) / (h - 1) * 479 + 0.5).astype(int) // 6
    bx = (np.arange(w) / (w - 1) * 639 + 0.5).astype(int) // 8
    return by, bx


def data_pixels(h: int, w: int) -> np.ndarray:
    """(H, W) bool: pixels whose table block (and every block within 3 pixels) has data."""
    by, bx = table_blocks(h, w)
    ok = ~distortion_zero_mask()[by[:, None], bx[None, :]]
    inner = ok.copy()
    for s in range(1, 4):
        inner[s:] &= ok[:-s]
        inner[:-s] &= ok[s:]
        inner[:, s:] &= ok[:, :-s]
        inner[:, :-s] &= ok[:, s:]
    return inner


# -- the shipped fits of the published table -----------------------------------------------
@pytest.mark.parametrize("name", REDWOOD_FITS)
def test_fit_matches_the_published_table(published: np.ndarray, name: str) -> None:
    fit = fitted_distortion_table(fit=name)
    assert fit.shape == published.shape == (80, 80, 5) and fit.dtype == np.float32
    pub_zero, fit_zero = published == 0, fit == 0
    mask_agreement = (pub_zero == fit_zero).mean()
    nz = ~pub_zero
    rel = np.abs(fit[nz] - published[nz]) / published[nz]
    baseline = np.abs(1.0 - published[nz]) / published[nz]  # "no distortion at all"
    per_bin = [
        float(np.median(np.abs(fit[..., b][nz[..., b]] / published[..., b][nz[..., b]] - 1)))
        for b in range(5)
    ]
    print(
        f"\nRedwood table {name}: zero mask agreement {mask_agreement:.4f}, median |rel err| "
        f"{np.median(rel):.5f} (p95 {np.percentile(rel, 95):.5f}, max {rel.max():.4f}); "
        f"'factor 1' baseline median {np.median(baseline):.5f}; per bin "
        + ", ".join(f"{e:.5f}" for e in per_bin)
    )
    centres = np.array([1.0, 3.0, 5.0, 7.0, 9.0])
    dz = np.abs(centres / fit[nz.all(-1)] - centres / published[nz.all(-1)])  # metres
    print(
        "undistorted depth difference at the bin centres, median (p95) cm: "
        + ", ".join(
            f"{c:.0f} m {100 * np.median(dz[:, b]):.1f} ({100 * np.percentile(dz[:, b], 95):.1f})"
            for b, c in enumerate(centres)
        )
    )
    assert mask_agreement >= 0.98
    assert np.median(rel) < 0.005
    assert np.percentile(rel, 95) < 0.03
    assert np.median(rel) < 0.5 * np.median(baseline)  # it captures the table's shape
    # at the far bins, where the distortion matters, the fit beats "no distortion" 2x
    for b in (2, 3, 4):
        base_b = np.median(
            np.abs(1 - published[..., b][nz[..., b]]) / published[..., b][nz[..., b]]
        )
        assert per_bin[b] < 0.5 * base_b


def test_zero_mask_rule_is_the_tables_border_exactly(published: np.ndarray) -> None:
    for b in range(5):
        np.testing.assert_array_equal(published[..., b] == 0, distortion_zero_mask())
    assert 0.10 < distortion_zero_mask().mean() < 0.12  # the table zeroes about 11 % of cells


def test_shipped_coefficients_are_the_least_squares_fit_of_the_table(published) -> None:
    from hybridnav.sim import noise

    refit = fit_distortion_coefficients(published, "fit-v1")
    np.testing.assert_allclose(refit, noise._FIT_COEFFS, rtol=0, atol=1e-6)
    assert noise._FIT_COEFFS.size <= 80  # compact: "a few dozen" numbers
    refit = fit_distortion_coefficients(published, "fit-v2")
    assert refit.shape == noise._FIT_V2_COEFFS.shape == (5, 45)
    np.testing.assert_allclose(refit, noise._FIT_V2_COEFFS, rtol=0, atol=1e-6)
    rms, corr = fit_residual_statistics(published)
    np.testing.assert_allclose(rms, noise._FIT_V2_RESIDUAL_RMS, rtol=1e-4)
    np.testing.assert_allclose(corr, noise._FIT_V2_RESIDUAL_CORR, rtol=0, atol=1e-4)
    # fit-v2's numbers, unit-region rule included, are a few hundred, not a table
    n_rule = sum(map(len, (noise._UNIT_LEFT_END, noise._UNIT_RIGHT_START))) + 2 * sum(
        map(len, (noise._UNIT_PATCH, noise._UNIT_HOLES))
    )
    n_v2 = refit.size + rms.size + 10 + len(noise._FIT_V2_FILTER) + n_rule
    print(f"\nfit-v2: {n_v2} numbers ({n_rule} of them the unit-region rule)")
    assert n_v2 < 500 < published.size / 50


def test_table_can_be_given_by_path_or_environment(published, monkeypatch, tmp_path) -> None:
    by_path = RedwoodNoise(table_path=SHARED_TABLE)
    np.testing.assert_array_equal(by_path.table, published)
    monkeypatch.setenv(TABLE_ENV_VAR, str(SHARED_TABLE))
    np.testing.assert_array_equal(make_depth_noise("redwood+").table, published)
    monkeypatch.delenv(TABLE_ENV_VAR)
    np.testing.assert_array_equal(RedwoodNoise().table, fitted_distortion_table())
    # the two tables give nearly the same noisy depth on a wall at 5 m (same draws)
    d = wall(5.0)
    a = RedwoodNoise(table_path=SHARED_TABLE)(d, np.random.default_rng(3))
    b = RedwoodNoise()(d, np.random.default_rng(3))
    both = (a > 0) & (b > 0)
    assert (a > 0).mean() == pytest.approx((b > 0).mean(), abs=0.002)
    assert np.median(np.abs(a[both] - b[both])) < 0.05  # a quantisation step at 5 m: ~9 cm


def test_bad_table_files_are_clear_errors(tmp_path, monkeypatch) -> None:
    with pytest.raises(FileNotFoundError, match="not found at .*HYBRIDNAV_REDWOOD_TABLE"):
        RedwoodNoise(table_path=tmp_path / "missing.npy")
    monkeypatch.setenv(TABLE_ENV_VAR, str(tmp_path / "also-missing.npy"))
    with pytest.raises(FileNotFoundError, match="also-missing"):
        make_depth_noise("redwood")
    monkeypatch.delenv(TABLE_ENV_VAR)
    bad = tmp_path / "bad.npy"
    np.save(bad, np.ones((80, 80), np.float32))
    with pytest.raises(ValueError, match=r"shape \(80, 400\) or \(80, 80, 5\)"):
        RedwoodNoise(table_path=bad)
    text = tmp_path / "text.npy"
    text.write_text("not an array")
    with pytest.raises(ValueError, match="not a NumPy"):
        RedwoodNoise(table_path=text)


# -- fit-v1 kept, fit-v2 made for the table's error spread -----------------------------------
# sha256 of fit-v1's table and of two frames of noise with it, as made before fit-v2 existed:
# the committed runs (env_config without redwood_fit) used these bits.
FIT_V1_TABLE_SHA256 = "0e5c75bfc18ee94783121f6181d7bb30e4cad733681cca5bb9ea7bacc2f7ed44"
FIT_V1_WALL_SHA256 = "0a63da4d34bfbd74d35ce340416c03376caa3ee68505a95f28236c32e24a59a7"
FIT_V1_PLUS_SHA256 = "9fdc8b2cdc263ca80c0577ccdad78fc70e628f794348151389aeda4921ddaad3"
# fit-v2's table: runs made with it replay only while these bits stay
FIT_V2_TABLE_SHA256 = "7da97aee6e9e7574ad3840e74c230224ff3d2f05a27021353bff2001f2c2fda3"


def _sha256(a: np.ndarray) -> str:
    import hashlib

    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def test_fit_v1_is_bit_for_bit_what_earlier_runs_used(monkeypatch) -> None:
    monkeypatch.delenv(TABLE_ENV_VAR, raising=False)
    assert _sha256(fitted_distortion_table(fit="fit-v1")) == FIT_V1_TABLE_SHA256
    model = RedwoodNoise(table="fit-v1")
    assert _sha256(model.table) == FIT_V1_TABLE_SHA256
    wall4 = model(wall(4.0, (64, 64)), np.random.default_rng(0))
    assert _sha256(wall4) == FIT_V1_WALL_SHA256
    depth = np.random.default_rng(1).uniform(0.2, 12.0, (120, 160)).astype(np.float32)
    plus = make_depth_noise("redwood+", table="fit-v1")(depth, np.random.default_rng(2))
    assert _sha256(plus) == FIT_V1_PLUS_SHA256


def test_fit_v2_table_is_pinned_made_once_and_read_only_inside(monkeypatch) -> None:
    from hybridnav.sim import noise

    monkeypatch.delenv(TABLE_ENV_VAR, raising=False)
    a = fitted_distortion_table()
    assert DEFAULT_REDWOOD_FIT == "fit-v2" and _sha256(a) == FIT_V2_TABLE_SHA256
    a[40, 40, 2] = 7.0  # a copy: the shared one is untouched
    noise._builtin_table.cache_clear()  # made afresh: the same bits
    assert _sha256(fitted_distortion_table(fit="fit-v2")) == FIT_V2_TABLE_SHA256
    assert _sha256(RedwoodNoise().table) == FIT_V2_TABLE_SHA256
    assert not noise._builtin_table("fit-v2").flags.writeable
    # from the shipped coefficients given explicitly: the same table
    same = fitted_distortion_table(noise._FIT_V2_COEFFS, fit="fit-v2")
    assert _sha256(same) == FIT_V2_TABLE_SHA256
    with pytest.raises(ValueError, match=r"fit-v2 has 45 coefficients per bin"):
        fitted_distortion_table(noise._FIT_COEFFS, fit="fit-v2")


def test_unit_mask_rule_is_the_tables_9m_region_of_factor_1_exactly(published) -> None:
    unit = distortion_unit_mask()
    np.testing.assert_array_equal(unit, (published[..., 4] == 1.0) & ~distortion_zero_mask())
    assert 0.15 < unit.sum() / (~distortion_zero_mask()).sum() < 0.18  # 912 of 5,600 blocks
    v2 = fitted_distortion_table(fit="fit-v2")
    assert np.all(v2[..., 4][unit] == 1.0)
    np.testing.assert_array_equal(v2 == 0, published == 0)  # the same border, every bin


def _lag1(x: np.ndarray, cells: np.ndarray) -> tuple[float, float]:
    """Lag-1 autocorrelation of x over `cells` along a row and along a column."""
    out = []
    for a, b, ok in ((x[:, :-1], x[:, 1:], cells[:, :-1] & cells[:, 1:]),
                     (x[:-1], x[1:], cells[:-1] & cells[1:])):  # fmt: skip
        out.append(float(np.corrcoef(a[ok], b[ok])[0, 1]))
    return out[0], out[1]


def test_fit_v2_has_the_tables_spread_per_bin_and_between_bins(published) -> None:
    from hybridnav.sim import noise

    pub = published.astype(np.float64)
    v2 = fitted_distortion_table(fit="fit-v2").astype(np.float64)
    v1 = fitted_distortion_table(fit="fit-v1").astype(np.float64)
    data = ~distortion_zero_mask()
    for b in range(5):  # mean and spread of every bin over its data blocks: the table's
        assert v2[..., b][data].mean() == pytest.approx(pub[..., b][data].mean(), abs=1e-6)
        assert v2[..., b][data].std() == pytest.approx(pub[..., b][data].std(), rel=1e-4)
    # fit-v1 lacks part of the spread in every bin (8-45 % of the std)
    lacking = [1 - v1[..., b][data].std() / pub[..., b][data].std() for b in range(5)]
    assert min(lacking) > 0.05
    # between bins (it sets the spread at depths between the bin centres): the residuals'
    # correlation is the table's where every bin is fitted; the tables' differ a little more,
    # as the 9 m bin is fitted on fewer blocks than the others
    np.testing.assert_allclose(np.corrcoef(v2[data].T), np.corrcoef(pub[data].T), atol=0.025)
    # the procedural residual: the table residual's RMS (by construction) and about its
    # correlation with the neighbouring block, along a row and a column
    cells = noise._fit_cells("fit-v2")
    smooth = noise._fit_basis(noise._FIT_V2_TERMS) @ noise._FIT_V2_COEFFS.T
    for b in range(5):
        r_pub, r_v2 = pub[..., b] - smooth[..., b], v2[..., b] - smooth[..., b]
        keep = cells[..., b]
        assert np.sqrt(np.mean(r_v2[keep] ** 2)) == pytest.approx(
            np.sqrt(np.mean(r_pub[keep] ** 2)), rel=2e-3
        )
        lag_pub, lag_v2 = _lag1(r_pub, keep), _lag1(r_v2, keep)
        print(
            f"bin {b}: residual lag-1 autocorrelation (row, column) table "
            f"{lag_pub[0]:.2f}, {lag_pub[1]:.2f}; fit-v2 {lag_v2[0]:.2f}, {lag_v2[1]:.2f}"
        )
        assert abs(lag_v2[0] - lag_pub[0]) < 0.15 and abs(lag_v2[1] - lag_pub[1]) < 0.15
        # noise, not the table: fit-v2's residual is uncorrelated with the table's
        assert abs(np.corrcoef(r_v2[keep], r_pub[keep])[0, 1]) < 0.1


WALL_DEPTHS = (1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0, 5.5, 6.0, 6.5, 7.0, 7.5, 8.0, 8.5,
               9.0, 9.5)  # fmt: skip


def wall_statistics(model: RedwoodNoise, z: float, frames: int = 6) -> tuple[float, ...]:
    """(bias, error std, dropout fraction) of a model on a 256x256 wall at z metres: the
    error over the returned pixels of `frames` frames (seeds 0, 1, ...)."""
    errors, dropped = [], 0
    for seed in range(frames):
        out = model(wall(z), np.random.default_rng(seed))
        errors.append(out[out > 0] - np.float32(z))
        dropped += int((out == 0).sum())
    e = np.concatenate(errors).astype(np.float64)
    return float(e.mean()), float(e.std()), dropped / (frames * 256 * 256)


def test_fit_v2_wall_error_spread_matches_the_published_table(published, monkeypatch) -> None:
    monkeypatch.delenv(TABLE_ENV_VAR, raising=False)
    real = RedwoodNoise(table_path=SHARED_TABLE)
    v1, v2 = RedwoodNoise(table="fit-v1"), RedwoodNoise(table="fit-v2")
    print("\nwall error std, 256x256, 6 frames: depth m, table m, fit-v1 m, fit-v2 m, "
          "v1/table, v2/table; bias mm table / v1 / v2")  # fmt: skip
    ratios_v1 = []
    for z in WALL_DEPTHS:
        (b_t, s_t, d_t), (b_1, s_1, d_1), (b_2, s_2, d_2) = (
            wall_statistics(m, z) for m in (real, v1, v2)
        )
        ratios_v1.append(s_1 / s_t)
        print(f"{z:4.1f} {s_t:.4f} {s_1:.4f} {s_2:.4f} {s_1 / s_t:.3f} {s_2 / s_t:.3f}; "
              f"{1e3 * b_t:+.1f} / {1e3 * b_1:+.1f} / {1e3 * b_2:+.1f}")  # fmt: skip
        assert s_2 == pytest.approx(s_t, rel=0.02), z  # the spread: within 2 %
        assert abs(b_2 - b_t) < 0.003 + 0.005 * s_t, z  # the bias: within a few mm
        assert d_2 == d_1 == d_t, z  # the same pixels return
    assert min(ratios_v1) < 0.9  # what fit-v2 is for: fit-v1 is too gentle


def test_fit_is_chosen_by_name_and_named_in_repr(monkeypatch, tmp_path) -> None:
    monkeypatch.delenv(TABLE_ENV_VAR, raising=False)
    assert REDWOOD_FITS == ("fit-v1", "fit-v2")
    default, v1 = RedwoodNoise(), RedwoodNoise(table="fit-v1")
    assert default.fit == "fit-v2" and v1.fit == "fit-v1" and default.table_path is None
    assert "table='fit-v2'" in repr(default) and "table='fit-v1'" in repr(v1)
    assert "table='fit-v1'" in repr(make_depth_noise("redwood+", table="fit-v1"))
    np.testing.assert_array_equal(v1.table, fitted_distortion_table(fit="fit-v1"))
    assert not np.array_equal(default.table, v1.table)
    d = wall(5.0, (64, 64))
    assert not np.array_equal(default(d, np.random.default_rng(0)), v1(d, np.random.default_rng(0)))
    for bad in ("fit-v3", "FIT-V2", "", 2):
        with pytest.raises(ValueError, match="unknown Redwood table fit .* 'fit-v1', 'fit-v2'"):
            RedwoodNoise(table=bad)
    with pytest.raises(ValueError, match="unknown Redwood table fit"):
        make_depth_noise("none", table="v2")
    # a pickled model keeps its fit; one pickled before fit-v2 (no `fit`) is fit-v1
    again = pickle.loads(pickle.dumps(v1))
    assert again.fit == "fit-v1" and np.array_equal(again.table, v1.table)
    state = v1.__getstate__()
    del state["fit"]
    old = RedwoodNoise.__new__(RedwoodNoise)
    old.__setstate__(state)
    assert old.fit == "fit-v1" and "fit-v1" in repr(old)


def test_a_table_file_wins_over_the_fit_name(published, monkeypatch) -> None:
    monkeypatch.delenv(TABLE_ENV_VAR, raising=False)
    by_path = RedwoodNoise(table_path=SHARED_TABLE, table="fit-v1")
    assert by_path.fit is None and by_path.table_path == str(SHARED_TABLE)
    np.testing.assert_array_equal(by_path.table, published)
    assert repr(by_path).endswith(f"table={str(SHARED_TABLE)!r})")
    monkeypatch.setenv(TABLE_ENV_VAR, str(SHARED_TABLE))  # the variable, too
    for fit in REDWOOD_FITS:
        np.testing.assert_array_equal(make_depth_noise("redwood", table=fit).table, published)


def test_env_config_chooses_the_fit_and_saved_configs_mean_fit_v1(monkeypatch) -> None:
    from hybridnav.sim.env import EnvConfig, PointNavEnv

    monkeypatch.delenv(TABLE_ENV_VAR, raising=False)
    assert EnvConfig().redwood_fit == "fit-v2"
    scene = box_room().build(SceneMeta("fit"))
    for fit in REDWOOD_FITS:
        env = PointNavEnv(EnvConfig(depth_noise="redwood+", redwood_fit=fit), scenes=[scene])
        assert env._depth_noise.fit == fit
    if SHARED_TABLE.is_file():  # a table file wins over the fit
        cfg = EnvConfig(depth_noise="redwood", redwood_table=str(SHARED_TABLE))
        assert PointNavEnv(cfg, scenes=[scene])._depth_noise.fit is None
    with pytest.raises(ValueError, match="EnvConfig.redwood_fit is not a built-in"):
        EnvConfig(redwood_fit="fit-v3")
    # a run saved before fit-v2 (no redwood_fit) reads back as fit-v1; a new one as saved
    saved = {"depth_noise": "redwood+", "redwood_table": None, "max_steps": 500}
    assert EnvConfig.from_saved(saved).redwood_fit == "fit-v1"
    as_made = {**saved, "redwood_fit": "fit-v1", "glossy_dropout": 0.0}  # no glossy floors then
    assert EnvConfig.saved_defaults(saved) == as_made
    assert EnvConfig.from_dict(saved).redwood_fit == "fit-v2"  # a config file: the default
    assert EnvConfig.from_saved({**saved, "redwood_fit": "fit-v2"}).redwood_fit == "fit-v2"
    committed = Path(__file__).resolve().parents[1] / "results/val_redwood+/hybrid/config.json"
    if committed.is_file():
        import json

        env_config = json.loads(committed.read_text())["env_config"]
        assert "redwood_fit" not in env_config
        assert EnvConfig.from_saved(env_config).redwood_fit == "fit-v1"


# -- the model is Habitat's algorithm --------------------------------------------------------
def reference_redwood(depth: np.ndarray, table: np.ndarray, t_max: float) -> np.ndarray:
    """Habitat's Redwood model with multiplier 0, restated pixel by pixel in plain Python."""
    h, w = depth.shape
    out = np.zeros_like(depth)
    for j in range(h):
        for i in range(w):
            y, x = j, i  # no jitter at multiplier 0
            z = float(depth[y - y % 2, x - x % 2])
            if z >= t_max:
                continue
            bx = int(x / (w - 1) * 639.0 + 0.5) // 8
            by = int(y / (h - 1) * 479.0 + 0.5) // 6
            i2 = int((z + 1) / 2)
            i1 = i2 - 1
            a = (z - (i1 * 2.0 + 1.0)) / 2.0
            f = (1 - a) * table[by, bx, min(max(i1, 0), 4)] + a * table[by, bx, min(i2, 4)]
            if f < 1e-5 or z == 0:
                continue
            q = round(35.130 / (z / f) * 8.0)
            out[j, i] = 35.130 * 8.0 / q if q > 1e-5 else 0.0
    return out


@pytest.mark.parametrize("shape", [(24, 32), (31, 17), (48, 64)])
def test_noiseless_path_matches_habitats_algorithm_pixel_by_pixel(shape, published) -> None:
    rng = np.random.default_rng(7)
    depth = rng.uniform(0.1, 11.0, shape).astype(np.float32)
    depth[rng.random(shape) < 0.05] = 0.0  # some no-return pixels
    for table, model in [
        (published, RedwoodNoise(multiplier=0.0, table_path=SHARED_TABLE)),
        (fitted_distortion_table(), RedwoodNoise(multiplier=0.0)),
        (fitted_distortion_table(fit="fit-v1"), RedwoodNoise(multiplier=0.0, table="fit-v1")),
    ]:
        got = model(depth, rng).astype(np.float64)
        want = reference_redwood(depth, table, 10.0)
        np.testing.assert_array_equal(got == 0, want == 0)
        # float32 vs float64 arithmetic may round a disparity that lies within ~1e-5 of a
        # half-integer the other way: allow that for a handful of pixels, one level apart
        same = np.isclose(got, want, rtol=2e-6, atol=0)
        assert same.mean() > 0.995
        q_got, q_want = K / got[~same], K / want[~same]
        np.testing.assert_allclose(np.abs(q_got - q_want), 1.0, atol=1e-3)


def test_even_pixel_snapping_reads_the_even_rows_and_columns() -> None:
    # odd rows or odd columns at 1 m, the rest at 3 m: the sensor only ever sees 3 m
    idx = np.indices((64, 64))
    depth = np.where((idx[0] % 2 == 1) | (idx[1] % 2 == 1), 1.0, 3.0).astype(np.float32)
    out = RedwoodNoise(multiplier=0.0)(depth, np.random.default_rng(0))
    ok = data_pixels(64, 64)
    assert ok.sum() > 2000
    assert np.all(np.abs(out[ok] - 3.0) < 0.15)


def test_border_of_the_image_has_no_return_as_in_habitat() -> None:
    out = RedwoodNoise(multiplier=0.0)(wall(2.0), np.random.default_rng(0))
    assert np.all(out[:4] == 0) and np.all(out[-4:] == 0)  # block rows 0-1 and 78-79
    assert np.all(out[:, :2] == 0) and np.all(out[:, -13:] == 0)  # columns 0, 76-79
    assert np.all(out[data_pixels(256, 256)] > 0)


# -- zeroing vs truncation ------------------------------------------------------------------
def test_far_wall_is_zeroed_by_redwood_and_truncated_by_redwood_plus() -> None:
    rng = np.random.default_rng(1)
    far = wall(12.0, (120, 160))
    assert np.all(make_depth_noise("redwood")(far, rng) == 0.0)
    plus = make_depth_noise("redwood+")(far, rng)
    assert np.all(plus == np.float32(10.0))
    # the threshold is T, configurable
    near = wall(6.0, (120, 160))
    assert np.all(make_depth_noise("redwood", max_depth=5.0)(near, rng) == 0.0)
    assert np.all(make_depth_noise("redwood+", max_depth=5.0)(near, rng) == np.float32(5.0))
    # below T both models agree (same draws), and Redwood+ never reports beyond T
    mid = wall(9.5, (120, 160))
    a = make_depth_noise("redwood")(mid, np.random.default_rng(2))
    b = make_depth_noise("redwood+")(mid, np.random.default_rng(2))
    assert b.max() <= 10.0
    np.testing.assert_array_equal(np.minimum(a, 10.0), b)


def test_infinite_depth_counts_as_beyond_the_threshold() -> None:
    d = wall(3.0, (32, 32))
    d[10:20, 10:20] = np.inf
    rng = np.random.default_rng(0)
    assert np.all(make_depth_noise("redwood")(d, rng)[12:18, 12:18] == 0.0)
    assert np.all(make_depth_noise("redwood+")(d, rng)[12:18, 12:18] == np.float32(10.0))


def test_no_return_stays_no_return_in_every_model() -> None:
    d = wall(3.0, (64, 64))
    d[20:40, 20:40] = 0.0
    for name in DEPTH_NOISE_NAMES:
        out = make_depth_noise(name, multiplier=0.0)(d, np.random.default_rng(0))
        assert np.all(out[22:38, 22:38] == 0.0), name


# -- statistics of the noise ----------------------------------------------------------------
def _errors(z: float, multiplier: float, seed: int = 0) -> np.ndarray:
    out = RedwoodNoise(multiplier=multiplier)(wall(z), np.random.default_rng(seed))
    return out[data_pixels(256, 256)] - z


def _random_std(z: float, multiplier: float) -> float:
    """Std of the random part of the error: two frames of one wall, independent draws."""
    model = RedwoodNoise(multiplier=multiplier)
    a = model(wall(z), np.random.default_rng(10))
    b = model(wall(z), np.random.default_rng(11))
    both = data_pixels(256, 256) & (a > 0) & (b > 0)
    return float(np.std(a[both] - b[both]) / math.sqrt(2.0))


def test_flat_wall_error_is_unbiased_and_grows_with_distance_and_multiplier() -> None:
    e2 = _errors(2.0, 1.0)
    assert abs(e2.mean()) < 0.01  # < 1 cm bias at 2 m
    # total error (distortion + noise + quantisation)
    t1, t4 = _errors(1.0, 1.0).std(), _errors(4.0, 1.0).std()
    assert t4 > 4 * t1
    # the random part: zero without noise, growing with distance (the disparity step
    # grows like z²) and with the multiplier
    r1, r4 = _random_std(1.0, 1.0), _random_std(4.0, 1.0)
    assert r4 > 4 * r1
    by_m = [_random_std(4.0, m) for m in (0.0, 0.5, 1.0, 2.0, 4.0)]
    print(
        f"\nflat wall, m = 1: error std {t1:.4f} m at 1 m, {t4:.4f} m at 4 m; random part "
        f"{r1:.4f} / {r4:.4f}; random part at 4 m for m = 0, 0.5, 1, 2, 4: "
        + ", ".join(f"{v:.4f}" for v in by_m)
    )
    assert by_m[0] == 0.0
    assert all(a < b for a, b in zip(by_m, by_m[1:], strict=False))
    assert _errors(4.0, 4.0).std() > _errors(4.0, 1.0).std()


def test_disparity_noise_has_habitats_sigma() -> None:
    # Away from the 640x480 table's cell edges and jitter, each pixel's disparity (in 1/8
    # units) is round(K·f/z + sigma·n), sigma = 8·0.027778·m. With m large enough that the
    # rounding is smooth, the spread of K/out around K·f/z estimates sigma.
    m, z = 6.0, 3.0  # 3 m is the centre of bin 1: f is that bin's entry
    model = RedwoodNoise(multiplier=m)
    by, bx = table_blocks(256, 256)
    exact = K * model.table[by[:, None], bx[None, :], 1] / z
    out = model(wall(z), np.random.default_rng(5))
    ok = data_pixels(256, 256) & (out > 0)
    resid = K / out[ok] - exact[ok]
    sigma = 8.0 * 0.027778 * m
    # rounding adds 1/12; jitter moves ~60 % of the pixels at m = 6 but on a flat wall it
    # only changes the (smooth) table cell, adding a little more
    assert resid.std() == pytest.approx(math.sqrt(sigma**2 + 1 / 12), rel=0.05)
    assert abs(resid.mean()) < 0.05


def test_quantisation_gives_few_levels_on_the_disparity_grid() -> None:
    for z in (1.0, 2.0, 4.0):
        out = RedwoodNoise(multiplier=0.0)(wall(z), np.random.default_rng(0))
        levels = np.unique(out[out > 0])
        assert len(levels) <= 12, (z, levels)  # the table's ±3 % at most
        q = K / levels.astype(np.float64)
        np.testing.assert_allclose(q, np.rint(q), atol=1e-3)  # 35.130·8 / integer
        # neighbouring levels are one 1/8 disparity step apart, ~z²/(8·35.13) in depth
        steps = np.diff(np.sort(q))
        assert np.all(np.isclose(steps, np.rint(steps), atol=1e-3)) and steps.min() >= 1 - 1e-3
    noisy = RedwoodNoise(multiplier=1.0)(wall(2.0), np.random.default_rng(0))
    q = K / noisy[noisy > 0].astype(np.float64)
    np.testing.assert_allclose(q, np.rint(q), atol=1e-3)  # noise is added before rounding


def _theory_other_stripe(multiplier: float) -> float:
    """P(a pixel reads a neighbouring 2-pixel stripe) under Habitat's pixel jitter."""
    s = 0.25 * multiplier
    k = np.arange(-12, 13)
    pk = ndtr((k + 0.5) / s) - ndtr((k - 0.5) / s)  # P(round(s·n) = k)
    p = 0.0
    for col in (0, 1):  # an even and an odd column in a stripe [0, 1]
        other = ((col + k) // 2) % 2 == 1  # the snapped source lies in the other stripe
        p += 0.5 * pk[other].sum()
    return float(p)


@pytest.mark.parametrize("multiplier", [1.0, 2.0])
@pytest.mark.parametrize("axis", [0, 1])
def test_pixel_jitter_matches_habitats_distribution(multiplier: float, axis: int) -> None:
    # 2-pixel stripes alternating 1 m and 2 m along one axis: a pixel reads the other
    # stripe exactly when its jittered, snapped source lies there.
    h = w = 256
    idx = np.indices((h, w))[axis]
    depth = np.where((idx // 2) % 2 == 0, 1.0, 2.0).astype(np.float32)
    model = RedwoodNoise(multiplier=multiplier)
    ok = data_pixels(h, w)
    ok[:4] = ok[-4:] = False
    ok[:, :4] = ok[:, -4:] = False
    hits = []
    for seed in range(3):
        out = model(depth, np.random.default_rng(seed))
        read = np.where(out < 1.5, 1.0, 2.0)
        hits.append((read != depth)[ok].mean())
    frac, want = float(np.mean(hits)), _theory_other_stripe(multiplier)
    n = 3 * ok.sum()
    assert abs(frac - want) < 5 * math.sqrt(want * (1 - want) / n) + 1e-3, (frac, want)


def test_same_seed_same_noise_different_seed_different_noise() -> None:
    d = np.random.default_rng(0).uniform(0.5, 9.0, (120, 160)).astype(np.float32)
    for name in ("redwood", "redwood+"):
        model = make_depth_noise(name)
        a = model(d, np.random.default_rng(42))
        b = make_depth_noise(name)(d, np.random.default_rng(42))
        c = model(d, np.random.default_rng(43))
        np.testing.assert_array_equal(a, b)
        assert (a != c).mean() > 0.1
        assert a.dtype == np.float32 and a.shape == d.shape


def test_a_pickled_model_gives_the_same_noise() -> None:
    model = RedwoodNoise(multiplier=1.5, truncate=True)
    d = wall(4.0, (60, 80))
    a = model(d, np.random.default_rng(9))
    state = model.__getstate__()
    assert "_delta" not in state and "_scaled_normal" not in state  # rebuilt, not shipped
    clone = pickle.loads(pickle.dumps(model))
    np.testing.assert_array_equal(clone(d, np.random.default_rng(9)), a)


def test_one_model_serves_several_image_sizes() -> None:
    import hybridnav.sim.noise as noise_module

    model = RedwoodNoise()
    shapes = [(120, 160), (256, 256), (120, 160), (480, 640), (2, 2)]
    for shape in shapes:
        out = model(wall(2.0, shape), np.random.default_rng(0))
        assert out.shape == shape and out.dtype == np.float32
    grids = noise_module._thread_cache("redwood_grids")
    assert {(h, w) for h, w, _ in grids} >= set(shapes)


def test_models_of_one_process_share_tables_and_buffers_without_mixing_frames() -> None:
    """Many envs in one worker: one copy of the tables and buffers, the same numbers."""
    import threading

    import hybridnav.sim.noise as noise_module

    a, b = RedwoodNoise(truncate=True), RedwoodNoise(truncate=True)
    assert a._padded is b._padded and a._delta is b._delta
    assert a._scaled_normal is b._scaled_normal
    other = RedwoodNoise(multiplier=2.0)  # another multiplier: other noise quantiles
    assert other._scaled_normal is not a._scaled_normal and other._padded is a._padded
    np.testing.assert_array_equal(other._scaled_normal, 2.0 * a._scaled_normal)
    rng = np.random.default_rng(5)
    frames = [rng.uniform(0.3, 12.0, (120, 160)).astype(np.float32) for _ in range(6)]
    alone = [
        [m(f, g) for f in frames]
        for m, g in ((a, np.random.default_rng(1)), (b, np.random.default_rng(2)))
    ]
    ga, gb = np.random.default_rng(1), np.random.default_rng(2)
    for k, f in enumerate(frames):  # interleaved, as a worker steps its envs in turns
        np.testing.assert_array_equal(a(f, ga), alone[0][k])
        np.testing.assert_array_equal(b(f, gb), alone[1][k])
    mine = noise_module._thread_cache("redwood_grids")[(120, 160, a._width)]
    seen = {}

    def in_thread() -> None:
        seen["out"] = a(frames[0], np.random.default_rng(1))
        seen["grids"] = noise_module._thread_cache("redwood_grids")[(120, 160, a._width)]

    t = threading.Thread(target=in_thread)
    t.start()
    t.join()
    assert seen["grids"] is not mine  # another thread works in buffers of its own
    np.testing.assert_array_equal(seen["out"], alone[0][0])


def test_none_is_the_identity_and_float64_input_is_accepted() -> None:
    d = np.random.default_rng(0).uniform(0.0, 12.0, (30, 40))
    out = make_depth_noise("none")(d, np.random.default_rng(0))
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, d.astype(np.float32))
    assert out is not d
    assert isinstance(make_depth_noise("none"), NoDepthNoise)
    for name in DEPTH_NOISE_NAMES:
        assert isinstance(make_depth_noise(name), DepthNoise)
        assert make_depth_noise(name).name == name


# -- bad input ------------------------------------------------------------------------------
@pytest.mark.parametrize("name", DEPTH_NOISE_NAMES)
def test_nan_and_negative_depth_are_clear_errors(name: str) -> None:
    model = make_depth_noise(name)
    d = wall(2.0, (8, 8))
    d[3, 4] = np.nan
    with pytest.raises(ValueError, match="depth image contains NaN"):
        model(d, np.random.default_rng(0))
    d[3, 4] = -0.5
    with pytest.raises(ValueError, match="negative depth"):
        model(d, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        model(np.ones((4, 4, 1), np.float32), np.random.default_rng(0))
    with pytest.raises(ValueError, match="float metres"):
        model(np.ones((4, 4), np.uint16), np.random.default_rng(0))


def test_unknown_noise_name_and_bad_parameters() -> None:
    with pytest.raises(ValueError, match="'none', 'redwood', 'redwood\\+'"):
        make_depth_noise("gaussian")
    assert make_depth_noise(" Redwood+ ").truncate
    with pytest.raises(ValueError, match="multiplier"):
        make_depth_noise("redwood", multiplier=-1.0)
    with pytest.raises(ValueError, match="max_depth"):
        make_depth_noise("redwood", max_depth=0.0)


# -- materials, on real renders -------------------------------------------------------------
@pytest.fixture(scope="module")
def pane_and_dark_frame():
    """From z = 3.5 looking at the wall at z = 0: a glass pane at z = 2 on the left half of
    the view and a dark board at z = 1.5 on the right half."""
    b = box_room(size=(4.0, 4.0), height=2.5)
    b.add_quad(
        np.array([[0.2, 0.1, 2.0], [2.0, 0.1, 2.0], [2.0, 2.4, 2.0], [0.2, 2.4, 2.0]]),
        SemanticClass.WINDOW,
        Material.GLASS,
    )
    b.add_box((2.0, 0.1, 1.5), (3.8, 2.4, 1.52), SemanticClass.WALL, Material.DARK)
    r = Renderer(CameraSpec.preset("locobot"))
    r.set_scene(b.build(SceneMeta("materials")))
    try:
        frame = r.render(
            np.array([2.0, 1.2, 3.5]), 0.0, outputs=("depth", "depth_opaque", "material")
        )
    except RendererUnavailable as e:  # pragma: no cover - depends on the machine
        pytest.skip(f"no EGL context here: {e}")
    finally:
        r.close()
    return frame


def test_glass_returns_what_lies_behind_the_pane(pane_and_dark_frame) -> None:
    f = pane_and_dark_frame
    glass = f.material == Material.GLASS
    assert glass.mean() > 0.2 and np.abs(f.depth[glass] - 1.5).max() < 0.01  # the pane
    depth_in = f.depth.copy()
    out = apply_materials(
        f.depth, f.depth_opaque, f.material, np.random.default_rng(0), dark_dropout=0.0
    )
    np.testing.assert_array_equal(f.depth, depth_in)  # ground truth left alone
    np.testing.assert_array_equal(out[glass], f.depth_opaque[glass])
    middle = glass & (np.arange(120) >= 30)[:, None] & (np.arange(120) < 90)[:, None]
    assert middle.sum() > 1000
    assert np.abs(out[middle] - 3.5).max() < 0.01  # the wall at z = 0 behind the pane
    np.testing.assert_array_equal(out[~glass], f.depth[~glass])
    lost = apply_materials(
        f.depth,
        f.depth_opaque,
        f.material,
        np.random.default_rng(0),
        dark_dropout=0.0,
        glass_dropout=1.0,
    )
    assert np.all(lost[glass] == 0.0)
    half = apply_materials(
        f.depth,
        f.depth_opaque,
        f.material,
        np.random.default_rng(0),
        dark_dropout=0.0,
        glass_dropout=0.5,
    )
    assert (half[glass] == 0).mean() == pytest.approx(0.5, abs=0.05)
    with pytest.raises(ValueError, match="depth_opaque"):
        apply_materials(f.depth, None, f.material, np.random.default_rng(0))


@pytest.mark.parametrize("p", [0.0, 0.3, 1.0])
def test_dark_surfaces_drop_out_with_the_given_probability(pane_and_dark_frame, p) -> None:
    f = pane_and_dark_frame
    dark = f.material == Material.DARK
    assert dark.mean() > 0.2 and np.abs(f.depth[dark] - 1.98).max() < 0.01  # board front
    out = apply_materials(
        f.depth, f.depth_opaque, f.material, np.random.default_rng(1), dark_dropout=p
    )
    assert (out[dark] == 0).mean() == pytest.approx(p, abs=0.03)
    kept = dark & (out > 0)
    np.testing.assert_array_equal(out[kept], f.depth[kept])
    matte = f.material == Material.MATTE
    np.testing.assert_array_equal(out[matte], f.depth[matte])


def test_materials_act_in_every_noise_setting(pane_and_dark_frame) -> None:
    f = pane_and_dark_frame
    glass, dark = f.material == Material.GLASS, f.material == Material.DARK
    for name in DEPTH_NOISE_NAMES:
        rng = np.random.default_rng(3)
        seen = make_depth_noise(name)(
            apply_materials(f.depth, f.depth_opaque, f.material, rng, dark_dropout=0.5), rng
        )
        inner = data_pixels(*f.depth.shape)
        inner[:30] = inner[90:] = False  # the rows that see the far wall through the pane
        assert np.median(seen[glass & inner]) == pytest.approx(3.5, abs=0.1), name
        assert (seen[dark & inner] == 0).mean() == pytest.approx(0.5, abs=0.06), name


def test_material_input_errors(pane_and_dark_frame) -> None:
    f = pane_and_dark_frame
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="material image shape"):
        apply_materials(f.depth, f.depth_opaque, f.material[:10], rng)
    with pytest.raises(ValueError, match="dark_dropout"):
        apply_materials(f.depth, f.depth_opaque, f.material, rng, dark_dropout=1.5)
    bad = f.depth_opaque.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="depth_opaque image contains NaN"):
        apply_materials(f.depth, bad, f.material, rng)


# -- fast paths: the same numbers as the plain calls -----------------------------------------
def env_normalised(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """The env's depth sensor normalisation, written out."""
    n = np.clip(x, np.float32(lo), np.float32(hi)) - np.float32(lo)
    return np.minimum(n * np.float32(1.0 / (hi - lo)), np.float32(1.0))


def scene_like_depth(shape: tuple[int, int], seed: int = 0) -> np.ndarray:
    """Depths over the whole table range and beyond T, with holes (0)."""
    rng = np.random.default_rng(seed)
    d = rng.uniform(0.2, 12.0, shape).astype(np.float32)
    d[rng.random(shape) < 0.05] = 0.0
    return d


@pytest.mark.parametrize("name", DEPTH_NOISE_NAMES)
@pytest.mark.parametrize("shape", [(120, 160), (7, 5)])
def test_out_strided_input_and_normalise_to_give_the_plain_calls_numbers(name, shape) -> None:
    model = make_depth_noise(name, multiplier=1.5)
    depth = scene_like_depth(shape)
    plain = model(depth, np.random.default_rng(4))
    buf = np.full(shape, -1.0, np.float32)
    got = model(depth, np.random.default_rng(4), out=buf)
    assert got is buf and got.tobytes() == plain.tobytes()
    two = np.zeros(shape + (2,), np.float32)  # the renderer's depth: a view of RG32F
    two[..., 0] = depth
    assert model(two[..., 0], np.random.default_rng(4)).tobytes() == plain.tobytes()
    for lo, hi in ((0.0, 10.0), (0.0, 4.0), (0.5, 10.0)):
        norm = model(depth, np.random.default_rng(4), normalise_to=(lo, hi))
        assert norm.tobytes() == env_normalised(plain, lo, hi).tobytes(), (lo, hi)
    assert 0.0 <= norm.min() and norm.max() <= 1.0
    with pytest.raises(ValueError, match="out must be"):
        model(depth, np.random.default_rng(0), out=np.empty(shape, np.float64))
    with pytest.raises(ValueError, match="out must be"):
        model(depth, np.random.default_rng(0), out=np.empty((shape[0] + 1, shape[1]), np.float32))
    with pytest.raises(ValueError, match="overlap"):
        model(buf, np.random.default_rng(0), out=buf)
    with pytest.raises(ValueError, match="normalise_to"):
        model(depth, np.random.default_rng(0), normalise_to=(5.0, 1.0))
    with pytest.raises(ValueError, match="normalise_to"):
        model(depth, np.random.default_rng(0), normalise_to="0-10")


@pytest.mark.parametrize("n", [4, 8, 19200, 6, 19201])
def test_fast_uint16_draws_are_numpys_and_leave_the_same_state(n) -> None:
    from hybridnav.sim.noise import _uint16_draws

    setups = {
        "fresh": lambda r: None,
        "after doubles": lambda r: r.random(3),
        "half a 64-bit output buffered": lambda r: r.integers(0, 2**32, 1, dtype=np.uint32),
    }
    for label, setup in setups.items():
        for make in (np.random.PCG64, np.random.MT19937, np.random.Philox):
            a, b = np.random.Generator(make(11)), np.random.Generator(make(11))
            setup(a)
            setup(b)
            want = a.integers(0, 2**16, n, dtype=np.uint16)
            got = _uint16_draws(n, b)
            assert got.dtype == np.uint16 and np.array_equal(got, want), (label, make)
            # whatever comes next is the same too
            assert np.array_equal(a.integers(0, 2**16, 7, dtype=np.uint16),
                                  b.integers(0, 2**16, 7, dtype=np.uint16))  # fmt: skip
            assert np.array_equal(a.random(5), b.random(5)), (label, make)


def test_materials_without_glass_or_dark_pixels_need_no_copy_and_draw_nothing() -> None:
    depth = scene_like_depth((24, 32))
    material = np.full(depth.shape, int(Material.MATTE), np.uint8)
    material[3:6, 4:9] = Material.TEXTURED_FLOOR
    a, b = np.random.default_rng(2), np.random.default_rng(2)
    same = apply_materials(depth, None, material, a, dark_dropout=0.5, copy=False)
    assert same is depth
    copied = apply_materials(depth, None, material, a, dark_dropout=0.5)
    assert copied is not depth and np.array_equal(copied, depth)
    assert a.random() == b.random()  # no draws without glass or dark pixels
    material[10, 10] = Material.DARK
    out = apply_materials(depth, None, material, a, dark_dropout=1.0, copy=False)
    assert out is not depth and out[10, 10] == 0.0 and depth[10, 10] > 0.0
    out[10, 10] = depth[10, 10]
    assert np.array_equal(out, depth)


# -- the compiled loops (numba) against the NumPy path ---------------------------------------
@pytest.mark.parametrize("truncate", [False, True])
@pytest.mark.parametrize("multiplier", [0.0, 1.0, 2.5])  # 2.5: the dense jitter sampler
@pytest.mark.parametrize("shape", [(120, 160), (31, 17), (1, 9)])
def test_compiled_noise_gives_the_numpy_paths_bits_and_draws(
    shape, multiplier, truncate, monkeypatch
) -> None:
    import hybridnav.sim.noise as noise_module

    if noise_module._kernel() is None:
        pytest.skip("numba is not installed: only the NumPy path exists")
    depth = scene_like_depth(shape, seed=3)
    flat = depth.reshape(-1)
    flat[::7] = np.inf  # beyond any threshold
    flat[3::11] = 10.0  # exactly T
    flat[5::13] = 1e-6  # nearly 0: huge disparity
    model = RedwoodNoise(multiplier=multiplier, truncate=truncate, max_depth=10.0)
    cases = [None, (0.0, 10.0), (0.0, 4.0), (0.5, 10.0), (0.0, 20.0)]

    def run() -> list[tuple[bytes, float]]:
        out = []
        for k, norm in enumerate(cases):
            rng = np.random.default_rng(k)
            got = model(depth, rng, normalise_to=norm)
            out.append((got.tobytes(), rng.random()))  # and the generator's state after
        return out

    compiled = run()
    monkeypatch.setattr(noise_module, "_KERNEL", False)  # the NumPy path
    assert run() == compiled


@pytest.fixture(scope="module")
def sensor_frames():
    """(plain frame, sensor frame) pairs of the pane-and-dark room from a few places."""
    b = box_room(size=(4.0, 4.0), height=2.5)
    b.add_quad(
        np.array([[0.2, 0.1, 2.0], [2.0, 0.1, 2.0], [2.0, 2.4, 2.0], [0.2, 2.4, 2.0]]),
        SemanticClass.WINDOW,
        Material.GLASS,
    )
    b.add_box((1.5, 0.1, 1.5), (3.8, 2.4, 1.52), SemanticClass.WALL, Material.DARK)
    r = Renderer(CameraSpec.preset("locobot"))
    r.set_scene(b.build(SceneMeta("materials")))
    pairs = []
    try:
        for x, yaw in ((2.0, 0.0), (2.4, 0.1), (1.8, -0.1)):
            eye = np.array([x, 1.2, 3.5])
            plain = r.render(eye, yaw, outputs=("depth", "depth_opaque", "material"))
            pairs.append((plain, r.render(eye, yaw, outputs=("sensor",))))
    except RendererUnavailable as e:  # pragma: no cover - depends on the machine
        pytest.skip(f"no EGL context here: {e}")
    finally:
        r.close()
    return pairs


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("dark, glass", [(0.5, 0.0), (0.3, 0.4), (0.0, 1.0), (0.0, 0.0)])
def test_sensor_materials_give_apply_materials_numbers_and_draws(
    sensor_frames, dark, glass, compiled, monkeypatch
) -> None:
    import hybridnav.sim.noise as noise_module

    if compiled and noise_module._kernel() is None:
        pytest.skip("numba is not installed: only the NumPy path exists")
    if not compiled:
        monkeypatch.setattr(noise_module, "_KERNEL", False)
    model = noise_module.SensorMaterials(dark_dropout=dark, glass_dropout=glass)
    for k, (f, s) in enumerate(sensor_frames):
        assert (f.material == Material.GLASS).any() and (f.material == Material.DARK).any()
        a, b = np.random.default_rng(k), np.random.default_rng(k)
        want = apply_materials(f.depth, f.depth_opaque, f.material, a, dark, glass)
        got = model(s.sensor, s.sensor_alpha, b)
        assert got.dtype == np.float32 and got.tobytes() == want.tobytes()
        assert a.random() == b.random()  # the same draws
    # two instances (two envs of one worker) in turns: each result is the same as alone
    other = noise_module.SensorMaterials(dark_dropout=dark, glass_dropout=glass)
    for k, (f, s) in enumerate(sensor_frames):
        want = apply_materials(
            f.depth, f.depth_opaque, f.material, np.random.default_rng(k), dark, glass
        )
        first = model(s.sensor, s.sensor_alpha, np.random.default_rng(k)).copy()
        second = other(s.sensor, s.sensor_alpha, np.random.default_rng(k))
        assert first.tobytes() == want.tobytes() and second.tobytes() == want.tobytes()
    s = sensor_frames[0][1]
    with pytest.raises(ValueError, match="sensor must be"):
        model(np.stack([s.sensor, s.sensor], axis=-1), s.sensor_alpha, np.random.default_rng(0))
    with pytest.raises(ValueError, match="alpha must be"):
        model(s.sensor, s.sensor_alpha.astype(np.int16), np.random.default_rng(0))
    with pytest.raises(ValueError, match="dark_dropout"):
        noise_module.SensorMaterials(dark_dropout=1.5)
