"""Registry ids and sets of DESIGN §2, and typed ``--set`` overrides (algorithms.registry / config)."""

import dataclasses

import pytest

from algorithms.config import Config, ConfigError, apply_overrides
from algorithms.registry import (
    SETS,
    VALID_FORMS,
    AlgoSpec,
    UnknownAlgorithm,
    expand,
    listing,
    name_for,
    parse,
)

# id -> the preset fields it must set (critics, n, mixture, target_smoothing, policy_delay, policy)
DDPG = {"critics": 1, "target_smoothing": False, "policy_delay": 1, "policy": "deterministic"}
TD3 = {"critics": 2, "target_smoothing": True, "policy_delay": 2, "policy": "deterministic"}
SAC = {"critics": 2, "target_smoothing": False, "policy_delay": 1, "policy": "gaussian"}
PRESETS = {
    "ddpg": dict(DDPG, n=1, mixture="fixed"),
    "mddpg-1": dict(DDPG, n=1, mixture="fixed"),
    "mddpg-3": dict(DDPG, n=3, mixture="fixed"),
    "mddpg-5": dict(DDPG, n=5, mixture="fixed"),
    "ddpg-5": dict(DDPG, n=5, mixture="fixed"),
    "mmddpg-8-avg": dict(DDPG, n=8, mixture="avg"),
    "mmddpg-8-min": dict(DDPG, n=8, mixture="min"),
    "mmddpg-8-avg1": dict(DDPG, n=8, mixture="avg1"),
    "mmddpg-2-avg1": dict(DDPG, n=2, mixture="avg1"),
    "mmddpg-1-avg": dict(DDPG, n=1, mixture="avg"),
    "td3": dict(TD3, n=1, mixture="fixed"),
    "td3-5": dict(TD3, n=5, mixture="fixed"),
    "td3-8-avg": dict(TD3, n=8, mixture="avg"),
    "sac": dict(SAC, n=1, mixture="fixed"),
    "sac-8-avg": dict(SAC, n=8, mixture="avg"),
}


@pytest.mark.parametrize("algo_id", sorted(PRESETS))
def test_preset_fields(algo_id):
    spec = parse(algo_id)
    canonical = CANONICAL.get(algo_id, algo_id)
    assert isinstance(spec, AlgoSpec) and spec.id == canonical
    cfg = spec.config()
    assert isinstance(cfg, Config) and cfg.algo == canonical
    for name, value in PRESETS[algo_id].items():
        assert getattr(cfg, name) == value, name


def test_presets_are_diffs_of_the_defaults():
    default = Config()
    assert parse("ddpg").config() == dataclasses.replace(default, algo="ddpg")
    td3 = parse("td3").config()
    assert (td3.target_noise, td3.target_noise_clip) == (0.2, 0.5)
    changed = {f.name for f in dataclasses.fields(Config) if getattr(td3, f.name) != getattr(default, f.name)}
    assert changed == {"algo", "critics", "target_smoothing", "policy_delay"}


CANONICAL = {"ddpg-5": "mddpg-5", "mddpg-1": "ddpg", "ddpg-1": "ddpg", "td3-1": "td3"}


def test_ddpg_n_equals_mddpg_n():
    # ddpg-<n> is another spelling of mddpg-<n>: same config, same canonical id (so same run ids).
    a, b = parse("ddpg-5").config(), parse("mddpg-5").config()
    assert a == b and a.algo == "mddpg-5"


@pytest.mark.parametrize(("spelling", "canonical"), [
    ("ddpg-1", "ddpg"), ("mddpg-1", "ddpg"), ("mmddpg-08-avg", "mmddpg-8-avg"), ("td3-1", "td3"),
    ("TD3-05-MIN", "td3-5-min"), ("sac-8-avg", "sac-8-avg"),
])
def test_ids_are_canonical(spelling, canonical):
    assert parse(spelling).id == canonical


def test_case_insensitive():
    spec = parse("MMDDPG-8-AVG")
    assert spec == parse("mmddpg-8-avg")
    assert spec.id == "mmddpg-8-avg" and spec.config().algo == "mmddpg-8-avg"
    assert parse("  TD3 ").id == "td3"


@pytest.mark.parametrize("bad", ["mmddpg-0-avg", "mmddpg-8-mean", "foo", "mmddpg-1-avg1", "mddpg",
                                 "mddpg-0", "mmddpg-8", "mddpg-5-avg", "td3-x", ""])
def test_malformed_ids_raise_one_line(bad):
    with pytest.raises(UnknownAlgorithm) as exc:
        parse(bad)
    message = str(exc.value)
    assert "\n" not in message
    assert VALID_FORMS in message
    for form in ("ddpg", "mddpg-<n>", "mmddpg-<n>", "td3", "sac"):
        assert form in message


@pytest.mark.parametrize("name", ["mve", "steve", "MVE", "mve-paper", "steve-paper"])
def test_model_based_ids_parse_and_name_back(name):
    spec = parse(name)
    cfg = spec.config()
    assert spec.id == name.lower() and name_for(cfg) == spec.id
    assert cfg.expansion == spec.id.split("-")[0] and cfg.n == 1 and cfg.mixture == "fixed"
    assert [s.id for s in expand(["ddpg", name])] == ["ddpg", spec.id]
    # settings that bench run changes keep the name; a remedy change shows in it
    assert name_for(apply_overrides(cfg, ["total_steps=3000", "eval_every=1000", "seed=3"])) == spec.id
    assert name_for(apply_overrides(cfg, ["horizon=5"])) == f"{spec.id}+horizon=5"


def test_model_based_presets():
    mve, steve, paper = parse("mve").config(), parse("steve").config(), parse("steve-paper").config()
    assert (mve.critics, mve.horizon, mve.model_members, mve.mve_target) == (1, 3, 1, "mean")
    assert parse("mve-paper").config().model_members == 1  # the reference's MVE has one model
    assert (steve.critics, steve.horizon, steve.model_members) == (2, 3, 2)
    assert (paper.critics, paper.model_members, paper.hidden, paper.model_hidden, paper.batch_size,
            paper.model_warmup, paper.updates_per_step, paper.model_updates_per_step) == (
        4, 4, (128, 128), (512,) * 7, 512, 10_000, 4.0, 4.0)
    # the -paper names need the reference sizes; an expansion config is never named after ddpg and back
    assert name_for(apply_overrides(mve, ["model_members=4"])) == "mve+model_members=4"
    assert parse("ddpg+expansion=mve+model_members=1").id == "mve"
    assert name_for(apply_overrides(parse("ddpg").config(), ["critics=2"])) == "ddpg+critics=2"
    assert parse("steve+critics=4").id == "steve+critics=4"


def test_sets():
    assert SETS["paper"] == ("mmddpg-8-avg", "ddpg", "td3", "sac", "mve", "steve")
    all_ids = [s.id for s in expand("all")]
    assert all_ids == ["mmddpg-8-avg", "ddpg", "td3", "sac", "mve", "steve", "mddpg-3", "mddpg-5", "mmddpg-8-min",
                       "mmddpg-8-avg1", "redq", "tqc"]
    assert [s.id for s in expand("paper")] == ["mmddpg-8-avg", "ddpg", "td3", "sac", "mve", "steve"]


def test_expand_lists_dedup_and_case():
    specs = expand("DDPG, td3,ddpg,mmddpg-8-AVG")
    assert [s.id for s in specs] == ["ddpg", "td3", "mmddpg-8-avg"]
    assert [s.id for s in expand(["sac", "paper"])] == ["sac", "mmddpg-8-avg", "ddpg", "td3", "mve", "steve"]
    with pytest.raises(UnknownAlgorithm):
        expand(" , ")


def test_listing_rows_parse():
    rows = listing()
    ids = [r["id"] for r in rows]
    assert {"ddpg", "mddpg-3", "mmddpg-8-avg", "td3", "sac", "mve", "steve", "mve-paper", "steve-paper"} <= set(ids)
    for row in rows:
        assert parse(row["id"]).config().critics == row["critics"]


# ---------------------------------------------------------------- typed overrides


def test_apply_overrides_types():
    cfg = apply_overrides(parse("mmddpg-8-avg").config(), ["n=5", "batch_size=256"])
    assert cfg.n == 5 and isinstance(cfg.n, int)
    assert cfg.batch_size == 256 and isinstance(cfg.batch_size, int)
    assert cfg.mixture == "avg" and cfg.algo == "mmddpg-8-avg"
    cfg = apply_overrides(Config(), {"hidden": "64,64", "gamma": "0.9", "autotune_alpha": "false",
                                     "total_steps": "1e6", "policy": "gaussian"})
    assert cfg.hidden == (64, 64) and cfg.gamma == 0.9 and cfg.autotune_alpha is False
    assert cfg.total_steps == 1_000_000 and isinstance(cfg.total_steps, int) and cfg.policy == "gaussian"


def test_apply_overrides_does_not_mutate():
    base = Config()
    apply_overrides(base, ["n=5"])
    assert base.n == 1


@pytest.mark.parametrize("overrides, needle", [
    (["nsteps=5"], "unknown key 'nsteps'"),
    (["batch_size=abc"], "expected int"),
    (["batch_size=1.5"], "expected int"),
    (["gamma=high"], "expected float"),
    (["autotune_alpha=maybe"], "expected bool"),
    (["n"], "key=value"),
    (["n=0"], "n must be >= 1"),
    (["mixture=mean"], "mixture must be one of"),
])
def test_apply_overrides_errors_one_line(overrides, needle):
    with pytest.raises(ConfigError) as exc:
        apply_overrides(Config(), overrides)
    message = str(exc.value)
    assert needle in message and "\n" not in message


def test_unknown_key_lists_valid_keys():
    with pytest.raises(ConfigError) as exc:
        apply_overrides(Config(), ["foo=1"])
    assert "batch_size" in str(exc.value) and "mixture" in str(exc.value)
