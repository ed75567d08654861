"""The planners of eval and online, on their own: which units a configuration asks for, with which keys, and
which are still to be done; nothing is read, fitted or simulated."""

from __future__ import annotations

from pathlib import Path

from nistbench import cache
from nistbench.bench import plan as bench_plan
from nistbench.online import plan as online_plan
from nistbench.online.config import OnlineConfig

FOLDS = [{"fold": 0, "train": ["a", "b"], "val": ["c"], "test": ["d"]},
         {"fold": 1, "train": ["c", "d"], "val": ["a"], "test": ["b"]}]


def test_eval_plans_every_cell_with_its_key_in_fold_seed_method_order():
    cells = bench_plan.plan_cells(FOLDS, ["Pred", "Manual"], [0, 1], {"Pred": "kp", "Manual": "km"})
    assert [(c.fold["fold"], c.seed, c.method) for c in cells] == [
        (0, 0, "Pred"), (0, 0, "Manual"), (0, 1, "Pred"), (0, 1, "Manual"),
        (1, 0, "Pred"), (1, 0, "Manual"), (1, 1, "Pred"), (1, 1, "Manual")]
    assert cells[0].key == cache.key("kp", FOLDS[0], 0) == bench_plan.cell_key("kp", FOLDS[0], 0)
    assert len({c.key for c in cells}) == 8  # method, fold and seed each change the key
    assert cells[0].name == "Pred__fold00__seed0"
    loto = {**FOLDS[0], "task": "usb"}
    assert bench_plan.plan_cells([loto], ["Pred"], [2], {"Pred": "kp"})[0].name == "Pred__fold00-usb__seed2"


def test_eval_keeps_the_cells_whose_stored_key_matches_and_groups_the_rest_by_fold():
    cells = bench_plan.plan_cells(FOLDS, ["Pred", "Manual"], [0], {"Pred": "kp", "Manual": "km"})
    stored = {cells[0].path(Path("c")): cells[0].key, cells[1].path(Path("c")): "stale"}
    todo = bench_plan.pending(cells, stored.get, Path("c"))
    assert todo == cells[1:]  # kept: the first; redone: a stale key and the missing ones
    assert bench_plan.pending(cells, stored.get, Path("c"), rerun=True) == cells
    units = bench_plan.by_fold(todo)
    assert [(f["fold"], [c.method for c in cs]) for f, cs in units] == [(0, ["Manual"]), (1, ["Pred", "Manual"])]
    loto = [{**f, "task": t} for t in ("usb", "dsub") for f in FOLDS]  # folds numbered within each task
    units = bench_plan.by_fold(bench_plan.plan_cells(loto, ["Pred"], [0, 1], {"Pred": "kp"}))
    assert [bench_plan.fold_label(f) for f, _ in units] == ["fold00-usb", "fold01-usb", "fold00-dsub", "fold01-dsub"]
    assert all(len(cs) == 2 for _, cs in units)


def test_online_plans_a_model_per_task_and_learned_method_and_paired_trials(tmp_path):
    config = OnlineConfig(dataset="d", tasks=("dsub", "usb"), trials=2, methods=("Pred", "Manual"))
    p = online_plan.plan_units(config, tmp_path, sim={"image_px": 64}, runs={"r0": "c0"}, labels="L")
    assert [(m["task"], m["method"]) for m in p.models] == [("dsub", "Pred"), ("usb", "Pred")]
    assert p.models[0]["path"] == str(tmp_path / "models" / "dsub" / "Pred.nbm")
    assert [t["run_id"] for t in p.trials] == ["dsub-pred-00", "dsub-pred-01", "dsub-manual-00", "dsub-manual-01",
                                               "usb-pred-00", "usb-pred-01", "usb-manual-00", "usb-manual-01"]
    seeds = {(t["task"], t["method"], t["k"]): t["seed"] for t in p.trials}
    assert seeds["dsub", "Pred", 1] == seeds["dsub", "Manual", 1]  # paired across methods
    assert seeds["usb", "Pred", 0] != seeds["dsub", "Pred", 0]
    pred = next(t for t in p.trials if t["run_id"] == "dsub-pred-00")
    manual = next(t for t in p.trials if t["run_id"] == "dsub-manual-00")
    assert pred["model"] == p.models[0]["path"] and pred["model_key"] == p.models[0]["key"]
    assert manual["model"] is None and manual["model_key"] is None
    relabelled = online_plan.plan_units(config, tmp_path, sim={"image_px": 64}, runs={"r0": "c0"}, labels="L2")
    assert relabelled.models[0]["key"] != p.models[0]["key"]  # new labels: retrain
    assert relabelled.trials[0]["key"] != p.trials[0]["key"]  # and rerun its trials
    assert relabelled.trials[2]["key"] == p.trials[2]["key"]  # Manual's trials do not depend on the labels
    resimulated = online_plan.plan_units(config, tmp_path, sim={"image_px": 128}, runs={"r0": "c0"}, labels="L")
    assert resimulated.models[0]["key"] == p.models[0]["key"] and resimulated.trials[2]["key"] != p.trials[2]["key"]


def test_online_model_seeds_add_models_and_trials_keeping_the_first_seeds_keys(tmp_path):
    """Three model seeds: three models per task and learned method, each driving the same trial seeds; the first
    seed's models, files, run ids and keys are those of a one-seed experiment; Manual's trials are not repeated."""
    one = OnlineConfig(dataset="d", tasks=("usb",), trials=2, methods=("Pred", "Manual"))
    three = OnlineConfig(dataset="d", tasks=("usb",), trials=2, methods=("Pred", "Manual"), model_seeds=3)
    args = dict(sim={"image_px": 64}, runs={"r0": "c0"}, labels="L")
    p1, p3 = online_plan.plan_units(one, tmp_path, **args), online_plan.plan_units(three, tmp_path, **args)
    assert [(m["method"], m["model_seed"], Path(m["path"]).name) for m in p3.models] == [
        ("Pred", 0, "Pred.nbm"), ("Pred", 1, "Pred-seed1.nbm"), ("Pred", 2, "Pred-seed2.nbm")]
    assert p3.models[0] == p1.models[0] and len({m["key"] for m in p3.models}) == 3
    assert [t["run_id"] for t in p3.trials] == ["usb-pred-00", "usb-pred-01", "usb-pred-s1-00", "usb-pred-s1-01",
                                                "usb-pred-s2-00", "usb-pred-s2-01", "usb-manual-00", "usb-manual-01"]
    assert [t for t in p3.trials if t["model_seed"] == 0] == p1.trials  # seed 0: the one-seed experiment's
    by = {(t["method"], t["model_seed"], t["k"]): t for t in p3.trials}
    assert by["Pred", 2, 1]["seed"] == by["Pred", 0, 1]["seed"] == by["Manual", 0, 1]["seed"]  # paired
    assert by["Pred", 2, 1]["model"] == p3.models[2]["path"] and by["Pred", 2, 1]["key"] != by["Pred", 0, 1]["key"]
    assert [online_plan.parse_model_file(Path(m["path"]).stem) for m in p3.models] == [
        ("Pred", 0), ("Pred", 1), ("Pred", 2)]
    assert online_plan.parse_model_file("Pred-MF") == ("Pred-MF", 0)
