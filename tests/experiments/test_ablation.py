"""Run groups in presets, the ablation preset, and the comparison of variant groups with a
reference (issue 7)."""

import json
import shutil
from types import SimpleNamespace

import numpy as np
import pytest

from uavnav.experiments import compare
from uavnav.experiments import stats as S
from uavnav.experiments.report.build import write_report
from uavnav.experiments.report.figures import FIGURES
from uavnav.experiments.reproduce import load_preset, plan_jobs

#: what each ablation variant removes, as the one config field that differs from the reference
ABLATED = {
    "no_residual": ("residual", False),
    "no_adaptive_alpha": ("adaptive_alpha", False),
    "no_gain": ("performance_gain", False),
    "no_resampling": ("noise_reset_every", 1),
    "no_double": ("double", False),
    "no_soft_update": ("target_update", "hard"),
    "no_smoothed_loss": ("loss_smoothing", 1.0),
    "no_lr_schedule": ("lr_schedule", "constant"),
    "no_noisy_head": ("noisy_head", False),
    "no_head_bias": ("head_bias_sigma", 0.0),
    "learnt_sigma": ("learn_sigma", True),
}


def _flat(cfg):
    return {f"{s}.{k}": v for s, fields in cfg.to_dict().items() for k, v in fields.items()}


# ---------------------------------------------------------------- groups in presets
def test_ablation_preset_differs_from_the_reference_in_exactly_the_removed_field():
    preset = load_preset("ablation")
    assert preset.kind == "ablation" and preset.reference == "improved"
    assert preset.seeds == (0, 1, 2, 3, 4) and preset.episodes == 5000
    assert set(preset.names) == {"improved", "noisy_dqn", "improved_grid", *ABLATED}
    ref = _flat(preset.config("improved"))
    assert ref["agent.name"] == "improved_noisy_dqn" and ref["agent.target_update_every"] == 1000
    for name, (field, value) in ABLATED.items():
        cfg = _flat(preset.config(name))
        differ = {k for k in cfg if cfg[k] != ref[k]}
        assert differ == {f"agent.{field}"}, name
        assert cfg[f"agent.{field}"] == value
        assert preset.group(name).removes  # a plain-language description for the report
    grid = _flat(preset.config("improved_grid"))  # the reference on the grid observation
    assert {k for k in grid if grid[k] != ref[k]} == {"env.obs_mode"}
    assert grid["env.obs_mode"] == "grid" and not preset.group("improved_grid").removes
    floor = preset.config("noisy_dqn").agent
    assert floor.name == "noisy_dqn" and floor.network == "noisy" and floor.noise_reset_every == 1
    # the preset's [train] table applies to every variant
    assert {preset.config(n).train.eval_maps for n in preset.names} == {50}


def test_tuned_ablation_adds_our_settings_back_to_the_tuned_agent_one_at_a_time():
    from uavnav import config as C
    from uavnav.experiments.reproduce import PRESET_DIR

    preset = load_preset("ablation-tuned")
    assert preset.kind == "ablation" and preset.reference == "tuned"
    assert not {0, 1} & set(preset.seeds) and len(preset.seeds) == 5  # not the tuning seeds
    tuned = C.load_toml(PRESET_DIR / "tuned" / "improved_noisy_dqn.toml")["agent"]
    ref = _flat(preset.config("tuned"))
    assert {f"agent.{k}": v for k, v in tuned.items()}.items() <= ref.items()
    assert ref["agent.noisy_head"] is False and ref["agent.learn_sigma"] is True  # none of ours
    added = {
        "with_noisy_head": {"agent.noisy_head": True},
        "with_plain_noisy_head": {"agent.noisy_head": True, "agent.head_bias_sigma": 0.0},
        "with_fixed_sigma": {"agent.learn_sigma": False},
    }
    assert set(preset.names) == {"tuned", *added}
    for name, fields in added.items():
        cfg = _flat(preset.config(name))
        assert {k: cfg[k] for k in cfg if cfg[k] != ref[k]} == fields, name


def test_jobs_build_each_group_with_its_real_agent(tmp_path):
    preset = load_preset("ablation", seeds=[0], agents=["improved", "no_double", "noisy_dqn"])
    jobs = {j.group: j for j in plan_jobs(tmp_path, preset, workers=3)}
    assert set(jobs) == {"improved", "no_double", "noisy_dqn"}
    assert jobs["no_double"].agent == "improved_noisy_dqn"
    assert jobs["no_double"].config["agent"]["double"] is False
    assert jobs["noisy_dqn"].agent == "noisy_dqn"
    assert jobs["improved"].outs[0].endswith("runs/improved/seed-0")


def test_ordinary_presets_keep_one_group_per_agent():
    smoke = load_preset("smoke")
    assert smoke.kind == "reproduce" and smoke.reference is None
    assert smoke.names == smoke.agents == ("dqn", "double_dqn", "noisy_dqn", "improved_noisy_dqn")
    assert all(g.set == () for g in smoke.groups)


def test_a_groups_own_settings_win_over_set():
    preset = load_preset("ablation")
    assert preset.config("no_residual", ["agent.residual=true"]).agent.residual is False
    assert preset.config("improved", ["agent.lr=1e-3"]).agent.lr == 1e-3


VARIANT_ERRORS = [
    ('[variants.a]\nagent = "ppo"\n', r"variants\.a\.agent: unknown agent 'ppo'"),
    ("[variants.a]\nset = []\n", r"variants\.a\.agent: unknown agent None"),
    ('[variants.a]\nagent = "dqn"\nset = ["agent.residul=false"]\n', r"group a: unknown field"),
    ('[variants.a]\nagent = "dqn"\nset = ["agent.lr=0"]\n', r"group a: agent\.lr"),
    ('[variants.a]\nagent = "dqn"\nset = ["lr"]\n', r"expected section\.field=value"),
    ('[variants.a]\nagent = "dqn"\nset = "agent.lr=1"\n', r"variants\.a: expected a list"),
    ('[variants.a]\nagent = "dqn"\nset = ["agent.name=dqn"]\n', r"agent\.name is set by"),
    ('[variants.a]\nagent = "dqn"\nset = ["train.seed=3"]\n', r"train\.seed is set by"),
    ('[variants.a]\nagent = "dqn"\nset = ["train.episodes=3"]\n', r"train\.episodes is set by"),
    ('[variants.a]\nagent = "dqn"\ncolour = "red"\n', r"variants\.a: unknown field\(s\) colour"),
    ('[variants."a/b"]\nagent = "dqn"\n', r"not a usable folder name"),
]


@pytest.mark.parametrize("table,message", VARIANT_ERRORS)
def test_bad_variants_are_refused_with_the_reason(tmp_path, table, message):
    path = tmp_path / "bad.toml"
    path.write_text("[reproduce]\nseeds = [0]\nepisodes = 3\n\n" + table)
    with pytest.raises((ValueError, TypeError), match=message):
        load_preset(str(path))


def test_bad_plans_of_variant_presets_are_refused(tmp_path):
    path = tmp_path / "bad.toml"
    base = '[variants.a]\nagent = "dqn"\n[variants.b]\nagent = "double_dqn"\n'
    path.write_text('[reproduce]\nreference = "c"\n' + base)
    with pytest.raises(ValueError, match="'c' is not one of the groups"):
        load_preset(str(path))
    path.write_text('[reproduce]\nkind = "ablation"\n' + base)
    with pytest.raises(ValueError, match="needs a reference group"):
        load_preset(str(path))
    path.write_text('[reproduce]\nagents = ["dqn"]\n' + base)
    with pytest.raises(ValueError, match="exclude each other"):
        load_preset(str(path))
    path.write_text('[reproduce]\nreference = "a"\n' + base)
    assert load_preset(str(path)).kind == "ablation"
    with pytest.raises(ValueError, match="must keep the reference group 'a'"):
        load_preset(str(path), agents=["b"])
    with pytest.raises(ValueError, match="'z' is not a group"):
        load_preset(str(path), agents=["a", "z"])
    path.write_text("[reproduce]\n" + base)
    assert load_preset(str(path)).kind == "sweep"  # variants without a reference: ranked


def test_cli_refuses_a_bad_variant_in_one_line(tmp_path, capsys):
    from uavnav.cli import main

    path = tmp_path / "bad.toml"
    path.write_text('[reproduce]\nseeds = [0]\n[variants.a]\nagent = "dqn"\nset = ["agent.x=1"]\n')
    assert main(["reproduce", "--preset", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "group a: unknown field agent.x" in err
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------- comparison statistics
def runs(returns, success, episodes_to_bound, reached=True):
    return [
        SimpleNamespace(
            final_return=r,
            heldout_success=s,
            episodes_to_bound=float(e),
            bound_episode=int(e) if reached else None,
        )
        for r, s, e in zip(returns, success, episodes_to_bound, strict=True)
    ]


REFERENCE = runs(
    [80.0, 82.0, 79.0, 81.0, 80.5], [0.9, 0.95, 0.9, 0.85, 0.9], [300, 320, 310, 290, 305]
)


def test_difference_intervals_are_seeded_and_bracket_the_point():
    a, b = [1.0, 2.0, 3.0, 4.0], [10.0, 11.0, 12.0]
    d = S.difference_interval(a, b, reps=500)
    assert d.point == pytest.approx(2.5 - 11.0) and d.low <= d.point <= d.high < 0
    assert d == S.difference_interval(a, b, reps=500)
    same = S.difference_interval([5.0, 5.0], [5.0, 5.0, 5.0], reps=100)
    assert (same.point, same.low, same.high) == (0.0, 0.0, 0.0)
    m = S.mean_interval([1.0, np.nan, 3.0], reps=200)
    assert m.point == 2.0 and m.n == 2 and 1.0 <= m.low <= m.high <= 3.0
    assert S.mean_interval([np.nan]) is None and S.difference_interval([], [1.0]) is None


def test_a_clearly_worse_variant_means_removing_it_hurts():
    worse = runs([20.0, 22.0, 19.0, 21.0, 20.0], [0.1, 0.0, 0.1, 0.05, 0.1], [1001] * 5, False)
    out = compare.compare_groups(
        {"improved": REFERENCE, "no_residual": worse},
        "improved",
        {"no_residual": "the residual connections"},
        reps=500,
    )
    ref, var = out
    assert ref.verdict is None and ref.metric("final_return").difference is None
    assert var.verdict == compare.HURTS
    assert [m.effect for m in var.metrics] == [-1, -1, -1]  # slower, lower return, less success
    assert var.conclusion.startswith("Removing the residual connections hurts")
    assert "(the component helps)" in var.conclusion
    diff = var.metric("final_return").difference
    assert diff.point == pytest.approx(20.4 - 80.5) and diff.high < 0
    assert var.metric("episodes_to_bound").difference.low > 0  # more episodes: worse
    assert var.reached == 0 and ref.reached == 5


def test_identical_groups_have_no_measurable_effect():
    out = compare.compare_groups(
        {"improved": REFERENCE, "same": list(REFERENCE)}, "improved", {"same": "nothing"}, reps=500
    )
    same = out[1]
    assert same.verdict == compare.NO_EFFECT
    assert all(m.effect == 0 for m in same.metrics)
    assert all(m.difference.low <= 0 <= m.difference.high for m in same.metrics)
    assert "no measurable effect" in same.conclusion


def test_direction_of_each_metric():
    # reaches the bound sooner, everything else the same: removing it *helps*
    faster = runs(
        [r.final_return for r in REFERENCE],
        [r.heldout_success for r in REFERENCE],
        [100, 110, 105, 95, 102],
    )
    mixed = runs(
        [20.0, 22.0, 19.0, 21.0, 20.0], [0.9, 0.95, 0.9, 0.85, 0.9], [100, 110, 105, 95, 102]
    )
    out = compare.compare_groups(
        {"ref": REFERENCE, "faster": faster, "mixed": mixed, "one": REFERENCE[:1]},
        "ref",
        {"faster": "X", "mixed": "Y"},
        reps=500,
    )
    by = {c.group: c for c in out}
    assert (
        by["faster"].verdict == compare.HELPS and "(the component hurts)" in by["faster"].conclusion
    )
    assert by["faster"].metric("episodes_to_bound").effect == 1
    assert by["mixed"].verdict == compare.MIXED
    assert by["one"].verdict == compare.TOO_FEW and "at least 2" in by["one"].conclusion
    # the same numbers give the same comparison (seeded bootstrap)
    assert compare.compare_groups({"ref": REFERENCE, "faster": faster}, "ref", reps=500) == (
        compare.compare_groups({"ref": REFERENCE, "faster": faster}, "ref", reps=500)
    )


def test_a_sweep_without_reference_is_ranked_by_heldout_success_then_return():
    low = runs([90.0, 91.0], [0.2, 0.3], [500, 500])
    high_a = runs([50.0, 52.0], [0.8, 0.8], [500, 500])
    high_b = runs([60.0, 61.0], [0.8, 0.8], [500, 500])
    out = compare.compare_groups({"low": low, "a": high_a, "b": high_b}, None, reps=200)
    assert all(c.verdict is None and c.conclusion == "" for c in out)
    assert [c.group for c in compare.ranked(out)] == ["b", "a", "low"]


# ---------------------------------------------------------------- the ablation report
def _fake_ablation(folder, kind="ablation", reference="improved"):
    from conftest import fake_reproduction, fake_run

    groups = {
        "improved": ("improved_noisy_dqn", 10, None),
        "no_residual": ("improved_noisy_dqn", None, "the residual connections"),
        "noisy_dqn": ("noisy_dqn", 25, "every Improved component"),
    }
    fake_reproduction(folder, [], seeds=(0, 1))
    meta = json.loads((folder / "reproduce.json").read_text())
    meta.update(
        kind=kind,
        preset="ablation",
        reference=reference,
        agents=["improved_noisy_dqn", "noisy_dqn"],
        groups={g: {"agent": a, "set": [], "removes": rm} for g, (a, _, rm) in groups.items()},
    )
    (folder / "reproduce.json").write_text(json.dumps(meta))
    for group, (agent, learned, _) in groups.items():
        for seed in (0, 1):
            run = fake_run(folder / "tmp", agent, seed, learned)
            (folder / "runs" / group).mkdir(parents=True, exist_ok=True)
            shutil.move(str(run), folder / "runs" / group / f"seed-{seed}")
    shutil.rmtree(folder / "tmp")


def test_ablation_report_compares_groups_with_the_reference(tmp_path):
    _fake_ablation(tmp_path)
    text = write_report(tmp_path, reps=200).read_text()
    assert text.startswith("# Ablation report: preset `ablation`")
    assert "3 groups x 2 seeds" in text
    assert "## Claims" not in text and "## Ablation" in text
    assert "`no_residual`: Removing the residual connections hurts" in text
    assert "| group | seeds |" in text  # the results table names groups, not agents
    assert "| `no_residual` | improved_noisy_dqn | none | the residual connections |" in text
    for name in FIGURES.values():
        assert (tmp_path / "figures" / name).read_bytes().startswith(b"\x89PNG")
    assert write_report(tmp_path, reps=200).read_text() == text  # uavnav plot: same bytes


def test_sweep_report_ranks_the_groups(tmp_path):
    _fake_ablation(tmp_path, kind="sweep", reference=None)
    text = write_report(tmp_path, reps=100).read_text()
    assert text.startswith("# Sweep report") and "## Comparison" in text
    assert "Ranked by held-out success" in text
    table = text[text.index("| rank |") :]
    assert table.index("`no_residual`") > table.index("`improved`")  # never succeeds: last


def test_differences_are_judged_together_at_the_bonferroni_level():
    # 3 variants x 3 metrics = 9 differences: each CI at 1 - 0.05 / 9 = 0.99444..., so that the
    # 9 together hold with 95%
    assert compare.family_level(0.95, 3) == pytest.approx(0.9944444444)
    assert compare.family_level(0.95, 1) == pytest.approx(1 - 0.05 / 3)
    # final return 1.5 below the reference: the 95% CI alone excludes 0, the 99.44% one does not
    lower = runs(
        [79.0, 79.5, 78.0, 78.5, 80.5],
        [r.heldout_success for r in REFERENCE],
        [r.episodes_to_bound for r in REFERENCE],
    )
    same = list(REFERENCE)
    groups = {"ref": REFERENCE, "lower": lower, "same": same, "same_too": same}
    ref_returns = [r.final_return for r in REFERENCE]
    returns = [r.final_return for r in lower]
    alone = S.difference_interval(returns, ref_returns, 0.95, 500)
    assert alone.high < 0, "the case needs a difference the 95% CI alone would call"
    by = {c.group: c for c in compare.compare_groups(groups, "ref", reps=500)}
    diff = by["lower"].metric("final_return").difference
    assert diff == S.difference_interval(returns, ref_returns, 1 - 0.05 / 9, 500)
    assert diff.low < 0 < diff.high and by["lower"].verdict == compare.NO_EFFECT


def test_a_ci_that_ends_at_zero_contains_zero():
    from uavnav.experiments.stats import Interval

    assert compare._effect(Interval(0.5, 0.0, 1.0, 5), +1) == 0
    assert compare._effect(Interval(-0.5, -1.0, 0.0, 5), -1) == 0
    assert compare._effect(Interval(0.5, 0.1, 1.0, 5), +1) == 1  # more, and more is better
    assert compare._effect(Interval(0.5, 0.1, 1.0, 5), -1) == -1  # more episodes: worse
    assert compare._effect(None, +1) == 0


def test_a_group_without_held_out_success_ranks_last():
    nan = float("nan")
    unknown = runs([100.0, 100.0], [nan, nan], [500, 500])  # the best return, no success value
    weak = runs([0.0, 0.0], [0.1, 0.1], [500, 500])
    out = compare.compare_groups({"unknown": unknown, "weak": weak}, None, reps=100)
    assert out[0].metric("heldout_success").value is None
    assert [c.group for c in compare.ranked(out)] == ["weak", "unknown"]


def test_each_groups_own_mean_is_a_plain_95_percent_ci():
    # only the differences are Bonferroni-adjusted (2 variants x 3 metrics: 1 - 0.05 / 6)
    lower = runs([70.0, 75.0, 72.0, 71.0, 74.0], [0.9] * 5, [300] * 5)
    groups = {"ref": REFERENCE, "lower": lower, "same": list(REFERENCE)}
    by = {c.group: c for c in compare.compare_groups(groups, "ref", reps=500)}
    assert by["lower"].level == pytest.approx(1 - 0.05 / 6)
    returns = [r.final_return for r in lower]
    assert by["lower"].metric("final_return").value == S.mean_interval(returns, 0.95, 500)
    assert by["lower"].metric("final_return").value != S.mean_interval(returns, 1 - 0.05 / 6, 500)


def test_differences_are_written_in_the_metrics_units():
    from uavnav.experiments.stats import Interval

    success = next(m for m in compare.COMPARED if m.name == "heldout_success")
    ret = next(m for m in compare.COMPARED if m.name == "final_return")
    # a difference of shares in percentage points: -1.0 -> -100 pp, -0.9 -> -90 pp
    assert compare.fmt(Interval(-1.0, -1.0, -0.9, 4), success, signed=True) == "-100 pp [-100, -90]"
    assert compare.fmt(Interval(0.75, 0.5, 1.0, 4), success) == "75% [50%, 100%]"
    assert compare.fmt(Interval(1.5, -0.25, 3.0, 4), ret, signed=True) == "+1.50 [-0.25, +3.00]"
