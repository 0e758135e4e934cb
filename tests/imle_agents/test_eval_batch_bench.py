"""``imle bench eval-batch``: the same evaluation in batches of 10 envs and in one batch."""

import json

import pytest

from imle_gym.errors import InvalidInput


def test_eval_batch_bench_times_both_batchings_and_writes_its_table(tmp_path):
    from imle_agents.bench.eval_batch import main

    main(["--episodes", "12", "--steps", "2", "--methods", "flow", "--out", str(tmp_path)])
    data = json.loads((tmp_path / "eval_batch.json").read_text())
    assert set(data["methods"]["flow"]) == {"10", "12"}
    assert all(s > 0 for s in data["methods"]["flow"].values())
    table = (tmp_path / "eval_batch.md").read_text()
    assert "Flow (1 step)" in table and "12 episodes of 2 steps" in table


def test_eval_batch_bench_refuses_an_unknown_method_and_a_batch_of_ten():
    from imle_agents.bench.eval_batch import main

    with pytest.raises(InvalidInput, match="unknown method 'ddim'.*diffusion, flow, imle"):
        main(["--methods", "ddim"])
    with pytest.raises(InvalidInput, match="over 10"):
        main(["--episodes", "10"])
    with pytest.raises(InvalidInput, match="--steps must be at least 1"):
        main(["--steps", "0"])
