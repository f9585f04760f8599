"""Compute accounting for REDQ and TQC (issue 12): FP/BP per critic update by the paper's Table II
definition (N critics, M target critics in REDQ's subset, K backups in one call) with every one of
the G updates per env step counted, and ``bench profile`` keeping the preset's G."""

import pytest

from algorithms.registry import parse
from tests.test_compute import ComputeInstrument, config, run


@pytest.mark.parametrize("algo_id, extra, fp, bp", [
    ("redq", ["updates_per_step=2", "policy_delay=2"], 2, 10),       # min over M = 2 of N = 10 target critics
    ("redq-3-avg", ["updates_per_step=2", "policy_delay=2"], 6, 10),  # M per backup, 3 backups in one call
    ("tqc", [], 5, 5),
])
def test_measured_counts_of_the_ensembles(algo_id, extra, fp, bp):
    inst = ComputeInstrument(flop_every=1000)
    run(algo_id, *extra, instrument=inst)
    t = inst.totals()
    assert (t["fp_per_critic_update"], t["bp_per_critic_update"]) == (fp, bp)
    cfg = config(algo_id, *extra)
    assert t["bp_calls_per_critic_update"] == cfg.critics
    assert t["prop_critic_update_critic_fwd"] == cfg.critics
    assert t["critic_updates"] == 100 * cfg.updates_per_step  # G updates per env step are all counted
    assert t["actor_updates"] == t["critic_updates"] / cfg.policy_delay
    assert t["flops_critic_fwd"] > 0 and t["flops_critic_bwd"] > 0


def test_profile_keeps_the_presets_updates_per_step():
    from bench.measure.profile import profile_config
    from bench.measure.profile_result import training_step_ms

    cfg = profile_config(parse("redq"), updates=200, warmup=100)
    assert (cfg.updates_per_step, cfg.update_every, cfg.total_steps, cfg.start_steps) == (20.0, 1, 110, 100)
    assert profile_config(parse("sac"), updates=200, warmup=100).total_steps == 300
    t = {"ms_env_step": 1.0, "ms_action_selection": 0.5, "ms_window_sampling": 0.5, "ms_update": 2.0}
    assert training_step_ms(t, 20.0) == 2.0 + 20 * 2.0  # one env step with its 20 updates
    assert training_step_ms(t) == 2.0 + 2.0
