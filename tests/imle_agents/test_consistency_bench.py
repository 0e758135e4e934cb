"""``imle bench consistency``: one IMLE checkpoint rolled out with and without temporal
consistency, the action change inside chunks and at hand-overs measured; other agents
are refused."""

import json
import sys
from pathlib import Path

import pytest

from imle_agents.bench import consistency

DATA = Path(__file__).resolve().parent.parent / "data"


def test_both_settings_are_measured_on_the_same_seeds(tmp_path, monkeypatch):
    argv = ["consistency", str(DATA / "pusht_imle_format1.zip"), "--episodes", "1",
            "--out", str(tmp_path)]
    monkeypatch.setattr(sys, "argv", argv)
    consistency.main()
    results = json.loads((tmp_path / "consistency.json").read_text())["results"]
    assert [r["consistency"] for r in results] == [False, True]
    for r in results:
        assert 0 <= r["success"] <= 1 and r["in_chunk_change"] > 0 and r["handover_change"] > 0
    assert "at a hand-over" in (tmp_path / "consistency.md").read_text()


def test_a_baseline_checkpoint_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["consistency", str(DATA / "pusht_flow_format1.zip"),
                                      "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="consistency is IMLE's inference"):
        consistency.main()
