"""The calibration benchmark's report: what share of the mismatch's cost a model wins back."""

import pytest

from benchmarks.calibration import COUNTS, recovered, to_markdown


def _result(env, known, calibrated, true, key):
    s = {}
    for m in ("lambda-rbf", "dmp"):
        s[f"{m}/known"] = {key: known, "success_pct" if key == "final_cm" else "final_cm": 0.0}
        for k in COUNTS:
            s[f"{m}/calibrated-{k}"] = {key: calibrated, "success_pct" if key == "final_cm" else "final_cm": 0.0}
        s[f"{m}/true"] = {key: true, "success_pct" if key == "final_cm" else "final_cm": 0.0}
    rows = [{"fit_error": {str(k): {"offset_deg": 0.5, "link_mm": 1.0, "lag_ms": 20.0} for k in COUNTS}}]
    return {"env": env, "tasks": 1, "summary": s, "rows": rows, "wall_s": 60.0}


def test_recovered_is_the_share_of_the_gap_in_cm_on_place_and_points_on_peghole():
    place = _result("TIRL-Place-v0", 2.0, 0.4, 0.0, "final_cm")  # 2 cm lost, 1.6 won back
    assert recovered(place, "lambda-rbf/calibrated-1") == pytest.approx(0.8)
    peg = _result("TIRL-PegHole-v1", 50.0, 90.0, 100.0, "success_pct")  # 50 points lost, 40 won back
    assert recovered(peg, "dmp/calibrated-5") == pytest.approx(0.8)
    text = to_markdown([place, peg], "python -m benchmarks.calibration")
    assert "| Place | 1 | lambda-rbf | calibrated-1 | 0.0 | 0.40 | 80% |" in text
    assert "| PegHole | 1 | dmp | calibrated-5 | 90.0 | 0.00 | 80% |" in text
