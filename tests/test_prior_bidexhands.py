"""The BiDexHands macro importer on a small file in its format and on the released file when it is present."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from crwm.dataset import macro_components, validate_macro_table
from crwm.errors import DatasetError
from crwm.importers.bidexhands import import_bidexhands
from crwm.prior import PriorContext, get_provider

RELEASED = Path(__file__).resolve().parents[2] / "shared" / "data" / "bidexhands_macro.csv"


def _write(path: Path, rows: list[list[str]]) -> Path:
    header = [
        "score",
        "r_reach_reward",
        "w_reach_reward",
        "active_reach_reward",
        "r_vel_penalty",
        "w_vel_penalty",
        "active_vel_penalty",
        "r_hand_dist_reward",
        "w_hand_dist_reward",
        "active_hand_dist_reward",
        "env_id",
        "seed",
    ]
    path.write_text("\n".join(",".join(r) for r in [header, *rows]) + "\n")
    return path


def test_small_file_keeps_raw_scores_names_skips_and_merges(tmp_path):
    rng = np.random.default_rng(0)
    rows = []
    for k in range(40):
        w1, w2, w3 = rng.integers(0, 11, 3) * 10
        rows.append(
            [f"{0.1 * w1 + 3:.3f}", "", str(w1), "1", "", str(w2), "1", "", str(w3), "1", "push", str(k)]
        )
    rows.append(["", "", "10", "1", "", "0", "1", "", "0", "1", "push", "99"])
    rows += [["0", "", "10", "1", "", "0", "1", "", "0", "0", "flat", str(k)] for k in range(5)]
    report = import_bidexhands(_write(tmp_path / "m.csv", rows))
    validate_macro_table(report.table)
    assert report.table.num_rows == 40
    assert max(report.table.column("fitness").to_pylist()) > 3  # raw, not squashed into [0, 1]
    assert report.skipped_rows == {"missing score": [41]}
    assert "flat" in report.skipped_tasks and "zero variance" in report.skipped_tasks["flat"]
    # reach_reward and hand_dist_reward are both hand_object_distance: one signed, summed weight.
    assert macro_components(report.table) == ["hand_object_distance", "object_velocity"]
    assert report.merged == {"hand_object_distance": ["hand_dist_reward", "reach_reward"]}
    w = np.array(report.table.column("w.hand_object_distance").to_pylist())
    raw = np.array([[float(r[2]), float(r[8])] for r in rows[:40]])
    assert np.allclose(w, raw.sum(1))
    assert np.allclose(
        report.table.column("w.object_velocity").to_pylist(), [-float(r[5]) for r in rows[:40]]
    )
    raw_prior = get_provider("fitness").estimate(
        report.table, ["hand_object_distance", "object_velocity", "score"], PriorContext(bootstrap=10)
    )
    assert raw_prior.edges_into_score(1)[0][0] == "hand_object_distance"


def test_file_without_the_format_columns_is_rejected(tmp_path):
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    with pytest.raises(DatasetError, match="the format is score, w_<name>"):
        import_bidexhands(tmp_path / "bad.csv")


@pytest.mark.skipif(not RELEASED.is_file(), reason="the released BiDexHands file is not present")
def test_released_file_imports_with_its_known_quirks():
    report = import_bidexhands(RELEASED)
    validate_macro_table(report.table)
    assert len(report.skipped_rows["missing score"]) == 80
    assert list(report.skipped_tasks) == ["shadow_hand_door_open_inward"]
    assert report.table.num_rows == 4244 - 80 - 383
    assert max(report.table.column("fitness").to_pylist()) == pytest.approx(12.12, abs=0.01)
    assert any("94%" in w for w in report.warnings)
    names = macro_components(report.table)
    assert "object_goal_distance" in names and "hand_object_distance" in names
    raw = get_provider("fitness").estimate(report.table, [*names, "score"], PriorContext(bootstrap=10))
    top = raw.edges_into_score(5)
    assert len(top) == 5 and all(abs(e) > 0 for _, e in top)
