"""Tests for dogbo.gp.features: FeatureTable exact lookup and validation, as_feature_map."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
import torch

from dogbo.gp.features import FeatureMap, FeatureTable, as_feature_map

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def make_table(n: int = 300, d: int = 4, m: int = 3, seed: int = 0) -> FeatureTable:
    gen = torch.Generator().manual_seed(seed)
    grid = torch.rand(n, d, generator=gen, dtype=torch.float64)
    values = torch.stack([grid.sum(-1) * (j + 1) + torch.sin(5 * grid[:, j % d]) for j in range(m)], dim=-1)
    return FeatureTable(grid, values)


# -- lookup -------------------------------------------------------------------------------------


def test_lookup_exact_with_batch_shape():
    t = make_table()
    gen = torch.Generator().manual_seed(1)
    rows = torch.randint(0, len(t), (2, 3, 7), generator=gen)
    X = t.grid[rows]
    idx = t.index(X)
    assert idx.shape == (2, 3, 7) and idx.dtype == torch.long
    assert torch.equal(idx, rows)
    out = t(X)
    assert out.shape == (2, 3, 7, 3) and out.dtype == torch.float64
    assert torch.equal(out, t.values[rows])


def test_lookup_all_rows_in_shuffled_order():
    t = make_table(n=1000)
    perm = torch.randperm(len(t), generator=torch.Generator().manual_seed(2))
    assert torch.equal(t.index(t.grid[perm]), perm)


def test_views_of_the_grid_take_the_range_shortcut_and_agree_with_the_search(monkeypatch):
    base = torch.rand(40, 3, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    t = FeatureTable(base[5:35], base[5:35].sum(-1, keepdim=True))  # the table's grid is a view too
    g = t.grid
    views = [g[7:19], g.unsqueeze(0)[:, 3:4], g[29:30], g, g.unsqueeze(0).expand(1, -1, -1)[:, 10:]]
    expected = [
        torch.arange(7, 19),
        torch.arange(3, 4).unsqueeze(0),
        torch.tensor([29]),
        torch.arange(30),
        torch.arange(10, 30).unsqueeze(0),
    ]
    for v, e in zip(views, expected):
        assert t._grid_rows(v) is not None
        assert torch.equal(t.index(v), e)
    # rows of the same storage that are not consecutive grid rows, or lie before the table's
    # grid, go through the search: the right rows, or the off-grid error
    assert t._grid_rows(g[::2]) is None and torch.equal(t.index(g[::2]), torch.arange(0, 30, 2))
    assert t._grid_rows(g.unsqueeze(0).expand(2, -1, -1)) is None
    assert t._grid_rows(base[0:6]) is None
    with pytest.raises(ValueError, match="5 of 6 query rows are not on the FeatureTable grid"):
        t.index(base[0:6])
    assert t._grid_rows(g[:, :2]) is None and t._grid_rows(g.clone()) is None
    # the shortcut still notices an in-place change of the grid
    g.mul_(1.0)
    with pytest.raises(RuntimeError, match="modified in place"):
        t.index(g[:3])


def test_lookup_float32_query_matches_rounded_grid():
    t = make_table()
    rows = torch.tensor([5, 17, 0, 299])
    X32 = t.grid[rows].float()
    out = t(X32)
    assert out.dtype == torch.float32
    assert torch.equal(out, t.values[rows].float())
    assert torch.equal(t.index(X32), rows)


def test_lookup_noncontiguous_and_negative_zero():
    grid = torch.tensor([[0.0, 0.5], [0.25, 0.0], [1.0, 1.0]], dtype=torch.float64)
    t = FeatureTable(grid, torch.tensor([[1.0], [2.0], [3.0]], dtype=torch.float64))
    q = torch.tensor([[-0.0, 0.5], [0.25, -0.0]], dtype=torch.float64)
    assert torch.equal(t.index(q), torch.tensor([0, 1]))
    big = torch.stack([t.grid, -t.grid], dim=-1)[..., 0]  # non-contiguous view of the same rows
    assert not big.is_contiguous()
    assert torch.equal(t.index(big), torch.arange(3))


def test_off_grid_query_raises_with_count_and_first_row():
    t = make_table()
    X = t.grid[:6].clone()
    X[2, 1] += 1e-12
    X[4, 0] = 2.0
    with pytest.raises(ValueError, match=r"2 of 6 query rows are not on the FeatureTable grid") as info:
        t(X)
    assert str(X[2].tolist()) in str(info.value)


def test_contains_reports_without_raising():
    t = make_table()
    X = t.grid[:4].clone()
    X[1] = 0.123456789
    assert t.contains(X).tolist() == [True, False, True, True]


def test_empty_query():
    t = make_table()
    out = t(torch.empty(0, t.dim, dtype=torch.float64))
    assert out.shape == (0, t.num_features)


def test_wrong_query_width_raises():
    t = make_table(d=4)
    with pytest.raises(ValueError, match="batch_shape x n x 4"):
        t(torch.rand(3, 5, dtype=torch.float64))


# -- validation ---------------------------------------------------------------------------------


def test_nan_values_raise_naming_column_and_count():
    t = make_table()
    values = t.values.clone()
    values[[3, 7], 1] = float("nan")
    values[9, 2] = float("inf")
    with pytest.raises(ValueError, match=r"2 NaN in column 1.*1 inf in column 2"):
        FeatureTable(t.grid, values)


def test_duplicate_rows_raise():
    t = make_table(n=50)
    grid = t.grid.clone()
    grid[10] = grid[3]
    grid[20] = grid[3]
    with pytest.raises(ValueError, match=r"duplicate rows: 1 distinct rows occur more than once \(2 surplus"):
        FeatureTable(grid, t.values)


def test_duplicate_rows_differing_only_in_zero_sign_raise():
    grid = torch.tensor([[0.0, 1.0], [-0.0, 1.0]], dtype=torch.float64)
    with pytest.raises(ValueError, match="duplicate"):
        FeatureTable(grid, torch.zeros(2, 1, dtype=torch.float64))


@pytest.mark.parametrize(
    "grid, values, match",
    [
        (torch.rand(5, 2), torch.rand(4, 1), "5 rows but values has 4"),
        (torch.rand(5), torch.rand(5, 1), "grid must be 2-D"),
        (torch.rand(5, 2), torch.rand(5), "values must be 2-D"),
        (torch.rand(0, 2), torch.rand(0, 1), "non-empty"),
        (torch.tensor([[0.0, float("nan")]]), torch.zeros(1, 1), "non-finite"),
    ],
)
def test_invalid_inputs_raise(grid, values, match):
    with pytest.raises(ValueError, match=match):
        FeatureTable(grid, values)


def test_numpy_inputs_and_properties():
    rng = np.random.default_rng(0)
    grid = rng.random((20, 3))
    values = rng.random((20, 2)).astype(np.float32)
    t = FeatureTable(grid, values)
    assert t.grid.dtype == torch.float64 and t.values.dtype == torch.float32
    assert (t.num_features, t.dim, len(t)) == (2, 3, 20)
    np.testing.assert_array_equal(t(torch.as_tensor(grid[[4]])).numpy(), values[[4]].astype(np.float64))


def test_in_place_modification_is_detected():
    t = make_table(n=20)
    t.grid.mul_(1.0)
    with pytest.raises(RuntimeError, match="modified in place"):
        t(t.grid[:2])


def test_subset():
    t = make_table(n=100)
    rows = torch.tensor([3, 50, 99, 0])
    s = t.subset(rows)
    assert len(s) == 4
    assert torch.equal(s(t.grid[[50, 0]]), t.values[[50, 0]])
    with pytest.raises(ValueError, match="not on the FeatureTable grid"):
        s(t.grid[[1]])
    mask = torch.zeros(100, dtype=torch.bool)
    mask[[7, 8]] = True
    assert torch.equal(t.subset(mask).values, t.values[[7, 8]])


# -- feature maps -------------------------------------------------------------------------------


def test_as_feature_map_wraps_and_checks_shape():
    fm = as_feature_map(lambda X: torch.stack([X.sum(-1), X.prod(-1)], dim=-1), 2)
    assert isinstance(fm, FeatureMap) and fm.num_features == 2
    X = torch.rand(3, 5, 4, dtype=torch.float64)
    out = fm(X)
    assert out.shape == (3, 5, 2)
    assert torch.allclose(out[..., 0], X.sum(-1))
    bad = as_feature_map(lambda X: X.sum(-1, keepdim=True), 2)
    with pytest.raises(ValueError, match="expected"):
        bad(X)
    with pytest.raises(ValueError, match="positive integer"):
        as_feature_map(lambda X: X, 0)


def test_feature_table_is_a_feature_map():
    assert isinstance(make_table(), FeatureMap)


def test_large_table_lookup_of_200k_rows():
    n, d = 200_000, 50
    gen = torch.Generator().manual_seed(3)
    grid = torch.rand(n, d, generator=gen, dtype=torch.float64)
    values = grid[:, :2].sum(-1, keepdim=True)
    t = FeatureTable(grid, values)
    perm = torch.randperm(n, generator=gen)
    X = grid[perm]
    tracemalloc.start()
    try:
        idx = t.index(X)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert torch.equal(idx, perm)
    assert torch.equal(t(X[:1000]), values[perm[:1000]])
    # numpy working memory of the lookup: blocks of rows, never anything like N x n
    assert peak < 400e6, f"lookup used {peak / 1e6:.0f} MB"


def test_hash_collisions_never_return_a_wrong_row(monkeypatch):
    import dogbo.gp.features as features

    # a deliberately weak hash (the column sum) so that distinct rows share keys
    monkeypatch.setattr(features, "_row_keys", lambda rows, coeffs: rows.astype(np.float64).sum(axis=1))
    grid = torch.tensor([[0.25, 0.5], [0.1, 0.2]], dtype=torch.float64)
    t = FeatureTable(grid, torch.tensor([[1.0], [2.0]], dtype=torch.float64))
    swapped = torch.tensor([[0.5, 0.25]], dtype=torch.float64)  # same key as row 0, not on the grid
    assert not t.contains(swapped).any()
    with pytest.raises(ValueError, match="1 of 1 query rows are not on the FeatureTable grid"):
        t(swapped)
    # distinct grid rows whose keys collide under every draw: reported, not silently merged
    with pytest.raises(ValueError, match="collision-free"):
        FeatureTable(torch.tensor([[0.25, 0.5], [0.5, 0.25]], dtype=torch.float64), torch.zeros(2, 1))
