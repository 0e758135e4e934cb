"""``imle bench train-step --only``: which variants run."""

import pytest


def test_train_step_bench_only_selects_by_name_keeps_ddpm_and_refuses_no_match():
    from imle_agents.bench.train_step import selected_variants

    chosen = selected_variants(["m=10, fp32"])
    assert list(chosen) == ["DDPM (Diffusion)",
                            "IMLE m=10, fp32, reuse 4 (CPU preset, no native bf16)"]
    with pytest.raises(SystemExit, match="matches no variant"):
        selected_variants(["no such variant"])
