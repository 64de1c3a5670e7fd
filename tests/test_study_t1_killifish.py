"""The killifish part of the T1 study (``studies/t1/killifish.py --quick``) runs on the data and
finds the replay's T1 on the edge of tracked vertices 21 and 0 (the data tests' marker)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "studies" / "t1" / "killifish.py"


# ~10 s; quick equivalents: the T1 replays of tests/test_replay_t1.py (synthetic tracks)
@pytest.mark.slow
def test_t1_killifish_quick(killifish_data, tmp_path):
    res = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--data", str(killifish_data),
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    R = json.loads((tmp_path / "results_killifish_quick.json").read_text())
    ref = R["a"]["ref"]
    assert ref["status"] == "success" and ref["n_t1"] == 1
    assert sorted(ref["t1_vertices"][0]) == [0, 21]
    assert abs(ref["t1_time"][0] - 7.0892) < 1e-3          # the T1 at 7.0892 h (README)
    # the located T1 moves by less than 1e-4 h between rtol 1e-5 and the reference 1e-7
    for row in R["a"]["rtol"]["ida"]["runs"]:
        assert row["n_t1"] == 1 and abs(row["error"][0]) < 1e-4
    # T1 events cost no extra steps before the T1 (the same run to 3 h, on and off)
    before = {r["t1_on"]: r for r in R["c"]}
    assert before[True]["n_t1"] == before[False]["n_t1"] == 0
    assert before[True]["steps"] == before[False]["steps"]
    for name in ("tables_killifish_quick.md", "t1_times_killifish_quick.png"):
        assert (tmp_path / name).stat().st_size > 0
