"""tools/compare_results.py: an ablation's comparison recomputed from its committed numbers."""

import importlib.util
import json
from pathlib import Path

TOOL = Path(__file__).resolve().parents[1] / "tools" / "compare_results.py"


def load_tool():
    spec = importlib.util.spec_from_file_location("compare_results", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run(seed, final_return, success, bound):
    return {
        "seed": seed, "episodes": 100, "curve_window": 10, "final_window": 10,
        "final_return": final_return, "final_steps": 28.0, "final_success": success,
        "final_collision": 0.0, "return_variance": 1.0, "bound_episode": bound,
        "best_average": 28.0, "near_limit": 0.0, "heldout_success": success,
        "heldout_steps": 28.0, "heldout_gap": 0.0, "wall_time": 1.0, "not_a_field": 1,
    }  # fmt: skip


def test_an_ablation_is_recomputed_from_results_json(tmp_path, capsys):
    ref = [run(s, 100.0 + s, 1.0, 50 + s) for s in range(4)]
    broken = [run(s, -10.0 - s, 0.0, None) for s in range(4)]  # never reaches the bound
    groups = {"ref": {"runs": ref}, "broken": {"runs": broken}}
    (tmp_path / "results.json").write_text(json.dumps({"groups": groups}))
    plan = {
        "kind": "ablation",
        "reference": "ref",
        "groups": {"ref": {}, "broken": {"removes": "X"}},
    }
    (tmp_path / "reproduce.json").write_text(json.dumps(plan))
    assert load_tool().main([str(tmp_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    # 1 variant x 3 metrics: each CI at 1 - 0.05 / 3 = 98.33%
    assert "at 98.33% each (1 variants x 3 metrics together at 95%)" in out[0]
    # censored at 101: 101 - 51.5 = +49.5 episodes; return -11.5 - 101.5 = -113.00; success -100
    assert out[1].startswith("- broken (4 seeds): hurts. episodes to the bound +50 [")
    assert "final return -113.00 [" in out[1] and "held-out success -100 pp [" in out[1]


def test_a_folder_that_is_not_an_ablation_is_refused_in_one_line(tmp_path, capsys):
    (tmp_path / "results.json").write_text(json.dumps({"groups": {}}))
    (tmp_path / "reproduce.json").write_text(json.dumps({"kind": "reproduction"}))
    assert load_tool().main([str(tmp_path)]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert load_tool().main([str(tmp_path / "missing")]) == 2
