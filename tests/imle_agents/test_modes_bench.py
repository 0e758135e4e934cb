"""``imle bench modes``: its metrics say what its docs say, and ``--methods`` /
``--seeds`` run each variant on every seed and report the mean."""

import json
import sys

import numpy as np

from imle_agents.bench import modes


def test_metrics_tell_covered_modes_from_averaged_samples():
    xs = np.linspace(-1, 1, 5)
    rng = np.random.default_rng(0)
    on_branches = np.stack([np.where(np.arange(200) % 2 == 0, 1, -1) * modes.branch(x)
                            for x in xs])
    result = modes.evaluate_samples(xs, on_branches, rng)
    assert result["modes_covered"] == 1.0 and result["averaged"] == 0.0
    assert result["w1"] < 0.1  # averaged samples are about 0.6 away

    one_branch = np.stack([np.full(200, modes.branch(x)) for x in xs])
    result = modes.evaluate_samples(xs, one_branch, rng)
    assert result["modes_covered"] == 0.5 and result["averaged"] == 0.0

    between = np.zeros((len(xs), 200))  # the mean of the two branches
    result = modes.evaluate_samples(xs, between, rng)
    assert result["modes_covered"] == 0.0 and result["averaged"] == 1.0


def test_variants_run_on_every_seed_and_report_the_mean(tmp_path, monkeypatch):
    argv = ["modes", "--steps", "3", "--seeds", "0,1", "--out", str(tmp_path),
            "--methods", "imle,wide=imle:epsilon=0.2+n_samples=5"]
    monkeypatch.setattr(sys, "argv", argv)
    modes.main()
    data = json.loads((tmp_path / "modes.json").read_text())
    assert list(data["results"]) == ["imle", "wide"] and data["seeds"] == [0, 1]
    for name, per_seed in data["per_seed"].items():
        assert len(per_seed) == 2
        for key in ("modes_covered", "averaged", "w1"):
            assert data["results"][name][key] == np.mean([r[key] for r in per_seed])
    assert (tmp_path / "modes.png").exists() and "wide" in (tmp_path / "modes.md").read_text()


def test_one_method_alone_runs_and_plots(tmp_path, monkeypatch):
    argv = ["modes", "--steps", "3", "--seeds", "0", "--out", str(tmp_path),
            "--methods", "m10=imle:n_samples=10"]
    monkeypatch.setattr(sys, "argv", argv)
    modes.main()
    assert list(json.loads((tmp_path / "modes.json").read_text())["results"]) == ["m10"]
    assert (tmp_path / "modes.png").exists()
