import json
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest

from dogbo.sim import reference
from dogbo.sim.controllers import registry

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "landscape.py"


def test_reference_map_is_the_published_grid():
    ref = reference.reference_map()
    assert ref.unit_grid.shape == (20000, 5) and ref.dog.shape == (20000,)
    assert 0 <= ref.unit_grid.min() and ref.unit_grid.max() <= 1
    # the published map's facts (its README): 16.7 % above DoG 10, maximum 87.2
    assert (ref.dog > 10).mean() == pytest.approx(0.167, abs=0.001)
    assert ref.dog.max() == pytest.approx(87.2, abs=0.1)
    np.testing.assert_allclose(np.stack([ref.lower, ref.upper]), registry.space("5d").bounds)


def test_compare_landscape_on_a_small_sample():
    out = reference.compare_landscape("hardware", n=24, nthread=1)
    ref = reference.reference_map()
    pick = np.random.default_rng(0).choice(20000, 24, replace=False)
    assert out["walk_frac_ref"] == pytest.approx((ref.dog[pick] > 10).mean(), abs=1e-4)
    assert 0 <= out["walk_frac_ours"] <= 1 and -1 <= out["cohen_kappa"] <= 1
    for key in ("t_step_bins_ref", "t_step_bins_ours", "k_placement_bins_ref", "k_placement_bins_ours"):
        assert len(out[key]) == 6
    table = reference.format_table(out)
    assert "Cohen's κ" in table and "`hardware`" in table


def test_compare_landscape_refuses_bad_input():
    with pytest.raises(ValueError, match="between 2 and 20000"):
        reference.compare_landscape("hardware", n=0)
    with pytest.raises(ValueError, match="unknown fidelity level"):
        reference.compare_landscape("real_robot", n=4)


def test_landscape_script_writes_json(tmp_path, monkeypatch, capsys):
    out = tmp_path / "l.json"
    argv = [str(SCRIPT), "--n", "8", "--level", "no_boom", "--nthread", "1", "--out", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    runpy.run_path(str(SCRIPT), run_name="__main__")
    data = json.loads(out.read_text())
    assert data["n"] == 8 and data["level"] == "no_boom"
    assert "| share with DoG > 10 |" in capsys.readouterr().out
