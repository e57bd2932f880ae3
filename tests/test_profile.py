"""drumpiv.piv.profile: streaming bins, merge, repeats, checks."""

from __future__ import annotations

import numpy as np
import pytest

from drumpiv.errors import InputError
from drumpiv.piv.profile import (
    PROFILE_COLUMNS,
    ProfileAccumulator,
    bin_edges,
    check_profile,
    combine_repeats,
    mean_with_spread,
)
from drumpiv.piv.strip import SliceField

H, D = 0.05, 0.002


def _fields(n_pairs, seed=0, n_vec=80, valid_p=0.9, vx_fn=lambda z: 0.3 * z / H):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_pairs):
        z = rng.uniform(-0.002, H + 0.002, n_vec)
        x = rng.uniform(-0.01, 0.01, n_vec)
        vx = vx_fn(z) + rng.normal(0, 0.02, n_vec) + rng.normal(0, 0.01)  # common per-pair term
        vz = rng.normal(0, 0.01, n_vec)
        valid = rng.random(n_vec) < valid_p
        out.append(SliceField(x, z, vx, vz, valid, np.ones(n_vec), int((~valid).sum()), n_vec))
    return out


def _serial(fields, edges, hw, **kw):
    acc = ProfileAccumulator(edges, hw, **kw)
    for f in fields:
        acc.add(f)
    return acc


def test_bin_edges_end_at_the_surface():
    e = bin_edges(H, D, 0.5)
    assert e[0] == 0.0 and e[-1] == pytest.approx(H)
    assert np.allclose(np.diff(e), np.diff(e)[0])
    assert abs(np.diff(e)[0] - 0.5 * D) < 0.5 * D / 10
    with pytest.raises(InputError):
        bin_edges(0.0, D)


def test_welford_equals_numpy_on_the_concatenated_samples():
    fields = _fields(30)
    edges = bin_edges(H, D)
    hw = 0.006
    prof = _serial(fields, edges, hw).result()
    x = np.concatenate([f.x_s_m for f in fields])
    z = np.concatenate([f.z_m for f in fields])
    vx = np.concatenate([f.vx_m_s for f in fields])
    vz = np.concatenate([f.vz_m_s for f in fields])
    ok = np.concatenate([f.valid for f in fields]) & (np.abs(x) <= hw) & (z >= 0) & (z <= H)
    idx = np.clip(np.searchsorted(edges, z, side="right") - 1, 0, len(edges) - 2)
    for i in range(len(edges) - 1):
        sel = ok & (idx == i)
        assert prof.n[i] == sel.sum()
        assert prof.vx_m_s[i] == pytest.approx(vx[sel].mean(), rel=1e-12, abs=1e-15)
        assert prof.vx_std_m_s[i] == pytest.approx(vx[sel].std(ddof=1), rel=1e-10)
        assert prof.vz_m_s[i] == pytest.approx(vz[sel].mean(), rel=1e-10, abs=1e-15)
    assert prof.n_pairs == 30
    assert 0.85 < prof.valid_fraction < 0.95


def test_merge_equals_serial():
    fields = _fields(41, seed=3)
    edges = bin_edges(H, D)
    serial = _serial(fields, edges, 0.006).result()
    parts = [_serial(fields[a:b], edges, 0.006) for a, b in ((0, 13), (13, 14), (14, 41))]
    merged = parts[0].merge(parts[1]).merge(parts[2]).result()
    for name in ("vx_m_s", "vx_std_m_s", "vx_sem_m_s", "n", "vz_m_s", "vz_std_m_s"):
        np.testing.assert_allclose(getattr(merged, name), getattr(serial, name), rtol=1e-10)
    assert merged.n_vectors_valid == serial.n_vectors_valid
    with pytest.raises(InputError):
        parts[0].merge(ProfileAccumulator(bin_edges(H, D, 1.0), 0.006))


def test_sem_from_pair_means_is_not_the_naive_one():
    # each pair carries a common offset (sd 0.01): the naive std/sqrt(n_vectors) misses it
    fields = _fields(200, seed=4, n_vec=200)
    prof = _serial(fields, bin_edges(H, D, 2.0), 0.01).result()
    naive = prof.vx_std_m_s / np.sqrt(prof.n)
    assert np.all(prof.vx_sem_m_s > 1.5 * naive)
    # and it is the right size: the offset sd / sqrt(pairs), plus a little noise
    expected = np.sqrt(0.01**2 + 0.02**2 / (prof.n / 200)) / np.sqrt(200)
    np.testing.assert_allclose(prof.vx_sem_m_s, expected, rtol=0.35)


def test_blocks_of_pairs():
    fields = _fields(40, seed=5, n_vec=400)
    p1 = _serial(fields, bin_edges(H, D, 2.0), 0.01).result()
    p4 = _serial(fields, bin_edges(H, D, 2.0), 0.01, block_pairs=4).result()
    np.testing.assert_allclose(p1.vx_m_s, p4.vx_m_s)
    assert np.all(p4.n_blocks == 10) and np.all(p1.n_blocks == 40)


def test_tables_and_xarray():
    prof = _serial(_fields(5), bin_edges(H, D), 0.006).result()
    df = prof.to_frame()
    assert tuple(df.columns[:5]) == PROFILE_COLUMNS
    ds = prof.to_xarray()
    assert ds["vx_m_s"].attrs["units"] == "m s-1"
    assert ds["z_m"].attrs["units"] == "m"
    np.testing.assert_allclose(ds["vx_m_s"].values, prof.vx_m_s)


def test_combine_repeats_mean_and_spread():
    edges = bin_edges(H, D, 2.0)
    offsets = [0.0, 0.01, 0.03]
    profs = [
        _serial(_fields(20, seed=s, vx_fn=lambda z, o=o: 0.3 * z / H + o), edges, 0.01).result()
        for s, o in enumerate(offsets)
    ]
    comb = combine_repeats(profs)
    vx = np.vstack([p.vx_m_s for p in profs])
    np.testing.assert_allclose(comb.vx_m_s, vx.mean(axis=0))
    np.testing.assert_allclose(comb.vx_std_m_s, vx.std(axis=0, ddof=1))
    np.testing.assert_allclose(comb.vx_sem_m_s, vx.std(axis=0, ddof=1) / np.sqrt(3))
    assert np.all(comb.n == sum(p.n for p in profs))
    assert combine_repeats(profs[:1]) is profs[0]
    other = _serial(_fields(5), bin_edges(0.9 * H, D, 2.0), 0.01).result()
    with pytest.raises(InputError):
        combine_repeats([profs[0], other])
    with pytest.raises(InputError):
        combine_repeats([])


def test_mean_with_spread():
    m, sd, sem, n = mean_with_spread([30.0, 31.0, 32.0])
    assert (m, n) == (31.0, 3)
    assert sd == pytest.approx(1.0) and sem == pytest.approx(1 / np.sqrt(3))
    m, sd, sem, n = mean_with_spread([30.0])
    assert m == 30.0 and np.isnan(sd) and n == 1


def test_check_profile_rejects_a_profile_with_almost_no_valid_vector():
    edges = bin_edges(H, D)
    good = _serial(_fields(5), edges, 0.006).result()
    assert check_profile(good) is good
    bad = _serial(_fields(5, valid_p=0.05), edges, 0.006).result()
    with pytest.raises(InputError, match="valid vectors"):
        check_profile(bad)
    with pytest.raises(InputError):
        check_profile(ProfileAccumulator(edges, 0.006).result())


def test_grids_that_differ_by_empty_bins_on_top_combine_and_trim():
    from drumpiv.piv.profile import trim_empty_bins

    long_edges = np.arange(0.0, 1.3 * H, 0.5 * D)
    short_edges = long_edges[:-3]  # a drum a little smaller: the same bins, fewer on top
    a = _serial(_fields(20, seed=1), long_edges, 0.01).result()
    b = _serial(_fields(20, seed=2), short_edges, 0.01).result()
    comb = combine_repeats([a, b])
    np.testing.assert_array_equal(comb.z_edges_m, long_edges)
    nb = len(b.z_m)
    both = (a.n[:nb] > 0) & (b.n > 0)
    np.testing.assert_allclose(comb.vx_m_s[:nb][both], 0.5 * (a.vx_m_s[:nb] + b.vx_m_s)[both])
    top = a.n[nb:] > 0  # only a has data there: the padding added nothing
    np.testing.assert_allclose(comb.vx_m_s[nb:][top], a.vx_m_s[nb:][top])
    t = trim_empty_bins(comb)
    filled = np.flatnonzero(comb.n > 0)
    np.testing.assert_array_equal(t.z_m, comb.z_m[filled[0] : filled[-1] + 1])
    np.testing.assert_array_equal(t.z_edges_m, comb.z_edges_m[filled[0] : filled[-1] + 2])
    assert t.n[0] > 0 and t.n[-1] > 0
