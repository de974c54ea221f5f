"""The before/after snapshot check of tools.trajectory_snapshot: it sees a one-ulp change."""

from __future__ import annotations

import numpy as np

from tools.trajectory_snapshot import compare, main


def test_compare_finds_a_one_ulp_difference_a_missing_array_and_nothing_in_equal_snapshots(
    tmp_path, capsys
):
    x = np.array([[0.1, np.nan], [2.0, -3.5]])
    a, b, c = tmp_path / "a.npz", tmp_path / "b.npz", tmp_path / "c.npz"
    np.savez(a, **{"s/base/impc/x": x, "s/base/impc/status": np.array("ok|None")})
    np.savez(b, **{"s/base/impc/x": x.copy(), "s/base/impc/status": np.array("ok|None")})
    y = x.copy()
    y[1, 0] = np.nextafter(2.0, 3.0)  # one ulp
    np.savez(c, **{"s/base/impc/x": y})
    # NaN equals NaN: an unchanged run's arrays hold NaN where nothing was computed.
    assert compare(a, b) == 0 and main(["compare", str(a), str(b)]) == 0
    # The one-ulp change and the status array that c lacks.
    assert compare(a, c) == 2 and main(["compare", str(a), str(c)]) == 1
    out = capsys.readouterr().out
    assert "differs: s/base/impc/x" in out and "s/base/impc/status" in out
