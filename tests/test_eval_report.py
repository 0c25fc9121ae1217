"""rb.eval_records, rb.eval_tables and rb.eval_report on hand-built records with known outcomes (no MuJoCo)."""

import json

import numpy as np
import pytest

from rb import eval_records, eval_tables
from rb import eval_report as er
from rbcore.errors import ConfigError, RbError

PNG = b"\x89PNG\r\n\x1a\n"

# Per method and run seed: (reoriented, success) for tasks 0..5 on the I-shape gripper.
I_OUTCOMES = {
    ("heuristic", 0): ("TTTTFF", "TTFFFF"),  # reorient 4/6, place 2/4, overall 2/6
    ("heuristic", 1): ("TTTFFF", "TTTFFF"),  # reorient 3/6, place 3/3, overall 3/6
    ("reorientbot", 0): ("TTTTTT", "TFTTTT"),  # reorient 6/6, place 5/6, overall 5/6
    ("reorientbot", 1): ("TTTTTT", "TTTTTT"),  # all
}
BASE_S = {"heuristic": 1.0, "reorientbot": 0.5, "reorientbot_k1": 0.7}


def record(method, task, seed, reoriented, success, gripper="i_shape", **kw):
    """A method record; reorientation figures follow ``BASE_S + task + 10 * seed`` where reoriented."""
    t = BASE_S[method] + task + 10 * seed if reoriented else None
    r = {
        "task": f"{task}:front",
        "task_seed": task,
        "face": "front",
        "pile_seed": 1000 + task,
        "target_class": "003_cracker_box" if task % 2 == 0 else "006_mustard_bottle",
        "gripper": gripper,
        "method": method,
        "run_seed": seed,
        "direct_planned": False,
        "reoriented": reoriented,
        "placed": success,
        "success": success,
        "adds_auc": 0.95 if success else 0.3,
        "planning_s": t,
        "execution_s": None if t is None else 2 * t,
        "trajectory_rad": None if t is None else 3 * t,
        "task_planning_s": 100 + (t or 0.0),
        "task_execution_s": 200 + (t or 0.0),
        "task_trajectory_rad": 300 + (t or 0.0),
        "robot_contacts": 0,
        "failure_stage": "" if success else ("placed_off_goal" if reoriented else "reorient_plan"),
        "failure": "" if success else "failed",
    }
    r.update(kw)
    return r


def direct(task, planned, stage="", gripper="i_shape"):
    """A direct pick-and-place filter record."""
    r = record("heuristic", task, 0, False, False, gripper=gripper, direct_planned=planned, failure_stage=stage)
    return dict(r, method="direct")


@pytest.fixture
def records():
    rs = []
    for (method, seed), (reo, suc) in I_OUTCOMES.items():
        for task in range(6):
            extra = {}
            if (method, seed, task) == ("reorientbot", 0, 1):
                extra = {"robot_contacts": 2, "failure_stage": "execution_contact"}
            rs.append(record(method, task, seed, reo[task] == "T", suc[task] == "T", **extra))
    stages = ["place_ik", "place_ik", "place_ik", "transport", "transport", "pick_ik"]
    rs += [direct(task, False, stage) for task, stage in enumerate(stages)]
    rs += [direct(6, True), direct(7, True)]
    # The L-shape gripper: one seed, 3 tasks; the heuristic solves task 0 only, ReorientBot all.
    for task in range(3):
        rs.append(record("heuristic", task, 0, True, task == 0, gripper="l_shape"))
        rs.append(record("reorientbot", task, 0, True, True, gripper="l_shape"))
        rs.append(direct(task, False, "pick_ik", gripper="l_shape"))
    return rs


def rows_by_method(records, gripper="i_shape", **kw):
    return {r.method: r for r in eval_tables.method_table(records, gripper, **kw)}


def test_rates_are_means_over_seeds(records):
    rows = rows_by_method(records)
    assert list(rows) == ["heuristic", "reorientbot"]
    h, rb = rows["heuristic"], rows["reorientbot"]
    assert (h.n_tasks, h.n_seeds) == (6, 2)
    assert h.reorient == pytest.approx((4 / 6 + 3 / 6) / 2 * 100)
    assert h.place == pytest.approx((2 / 4 + 3 / 3) / 2 * 100)
    assert h.overall == pytest.approx((2 / 6 + 3 / 6) / 2 * 100)
    assert h.overall_std == pytest.approx(np.std([100 * 2 / 6, 100 * 3 / 6], ddof=1))
    assert (h.overall_min, h.overall_max) == pytest.approx((100 * 2 / 6, 50.0))
    assert (rb.reorient, rb.place, rb.overall) == pytest.approx((100.0, (5 / 6 + 1) / 2 * 100, (5 / 6 + 1) / 2 * 100))
    assert rb.robot_contact_tasks == 1
    assert dict(h.failure_stages) == {"reorient_plan": 5, "placed_off_goal": 2}
    assert h.failure_stages[0] == ("reorient_plan", 5)
    assert dict(rb.failure_stages) == {"execution_contact": 1}


def test_timing_medians_cover_only_pairs_every_method_solved(records):
    rows = rows_by_method(records)
    # Both solved: (task 0, seed 0), (0, 1), (1, 1), (2, 1). The heuristic also solved (1, 0), ReorientBot (2..5, 0):
    # those must not enter (they would move both medians).
    h, rb = rows["heuristic"], rows["reorientbot"]
    assert h.n_common == rb.n_common == 4
    assert h.planning_s == pytest.approx(11.5)  # of 1, 11, 12, 13
    assert h.execution_s == pytest.approx(23.0)
    assert h.trajectory_rad == pytest.approx(34.5)
    assert rb.planning_s == pytest.approx(11.0)  # of 0.5, 10.5, 11.5, 12.5
    # Whole-task medians: over each method's own successes (heuristic: 1, 2, 11, 12, 13).
    assert h.task_planning_s == pytest.approx(111.0)
    assert h.task_execution_s == pytest.approx(211.0)
    assert h.task_trajectory_rad == pytest.approx(311.0)


def test_methods_choose_the_compared_set(records):
    alone = rows_by_method(records, methods=["heuristic"])
    assert list(alone) == ["heuristic"]
    assert alone["heuristic"].n_common == 5
    assert alone["heuristic"].planning_s == pytest.approx(11.0)
    with pytest.raises(ConfigError, match="known: heuristic, reorientbot"):
        eval_tables.method_table(records, "i_shape", methods=["drill"])


def test_medians_without_common_tasks_are_none(records):
    never = [dict(r, success=False) for r in records if r["method"] == "heuristic"]
    rows = rows_by_method(never + [r for r in records if r["method"] == "reorientbot"])
    assert rows["reorientbot"].n_common == 0
    assert rows["reorientbot"].planning_s is None
    assert rows["heuristic"].task_planning_s is None
    assert rows["heuristic"].overall == 0.0


def test_single_seed_has_no_spread(records):
    rows = rows_by_method(records, "l_shape")
    h = rows["heuristic"]
    assert (h.n_tasks, h.n_seeds, h.overall_std) == (3, 1, None)
    assert h.overall == h.overall_min == h.overall_max == pytest.approx(100 / 3)
    assert h.n_common == 1
    assert "±" not in er.markdown_table(list(rows.values()), "l_shape")


def test_direct_summary(records):
    d = eval_tables.direct_summary(records, "i_shape")
    assert (d.n_tasks, d.planned, d.kept) == (8, 2, 6)
    assert d.rate == pytest.approx(25.0)
    assert d.stages == (("place_ik", 3), ("transport", 2), ("pick_ik", 1))
    repeated = [*records, direct(6, True)]
    assert eval_tables.direct_summary(repeated, "i_shape").n_tasks == 8
    unlabelled = eval_tables.direct_summary([*records, direct(8, False)], "i_shape")
    assert dict(unlabelled.stages)[eval_records.NO_STAGE] == 1
    with pytest.raises(RbError, match="disagree"):
        eval_tables.direct_summary([*records, direct(6, False, "pick_ik")], "i_shape")


def test_bad_input_raises(records):
    with pytest.raises(ConfigError, match="present: i_shape, l_shape"):
        eval_tables.method_table(records, "v_shape")
    with pytest.raises(RbError, match="two records"):
        eval_tables.method_table([*records, records[0]], "i_shape")
    broken = dict(records[0])
    del broken["success"]
    with pytest.raises(RbError, match="lacks success"):
        eval_tables.method_table([broken], "i_shape")


def test_class_success(records):
    cs = {(c.method, c.target_class): c for c in eval_tables.class_success(records, "i_shape")}
    # Heuristic: cracker box (tasks 0, 2, 4) solved at (0, 0), (0, 1), (2, 1); mustard (1, 3, 5) at (1, 0), (1, 1).
    assert (cs["heuristic", "003_cracker_box"].successes, cs["heuristic", "003_cracker_box"].n) == (3, 6)
    assert cs["heuristic", "006_mustard_bottle"].percent == pytest.approx(100 * 2 / 6)
    assert cs["reorientbot", "006_mustard_bottle"].successes == 5


def test_load_records_skips_a_truncated_last_line_only(tmp_path, records):
    lines = [json.dumps(r) for r in records[:4]]
    path = tmp_path / "eval.jsonl"
    path.write_text("\n".join(lines[:3]) + "\n\n" + lines[3][:40])
    with pytest.warns(UserWarning, match="truncated"):
        assert eval_records.load_records(path) == records[:3]
    path.write_text("\n".join([lines[0], lines[1][:40], lines[2]]) + "\n")
    with pytest.raises(RbError, match=r"eval\.jsonl:2: corrupt"):
        eval_records.load_records(path)
    path.write_text("\n".join([lines[0], "[1, 2]", lines[2]]) + "\n")
    with pytest.raises(RbError, match="JSON object"):
        eval_records.load_records(path)
    with pytest.raises(RbError, match="no eval records"):
        eval_records.load_records(tmp_path / "missing.jsonl")


def test_markdown_table_shows_the_paper_beside_ours(records):
    md = er.markdown_table(eval_tables.method_table(records, "i_shape"), "i_shape")
    lines = md.splitlines()
    assert lines[0] == "| method | reorient % | place % | overall % | planning s | execution s | trajectory rad |"
    ours = lines.index("| heuristic | 58.3 | 75.0 | 41.7 ± 11.8 [33.3, 50.0] | 11.5 | 23.0 | 34.5 |")
    assert lines[ours + 1] == "| heuristic (paper) | 71.9 | 81.0 | 58.2 | 3.3 | 4.0 | 4.2 |"
    assert "| ReorientBot (paper) | 97.9 | 95.1 | 93.2 | 2.5 | 3.2 | 3.3 |" in lines
    l_md = er.markdown_table(eval_tables.method_table(records, "l_shape"), "l_shape")
    assert "| heuristic (paper) | 74.0 | 58.3 | 43.2 | 3.0 | 3.6 | 3.6 |" in l_md


def test_summary_json(records):
    s = er.summary_json(records, "i_shape")
    json.dumps(s, allow_nan=False)
    assert s["gripper"] == "i_shape"
    assert s["direct"] == {
        "n_tasks": 8,
        "planned": 2,
        "rate": 25.0,
        "kept": 6,
        "stages": {"place_ik": 3, "transport": 2, "pick_ik": 1},
    }
    h = s["methods"]["heuristic"]
    assert (h["reorient"], h["place"], h["overall"], h["overall_std"]) == (58.33, 75.0, 41.67, 11.79)
    assert (h["planning_s"], h["n_common"], h["n_seeds"], h["n_tasks"]) == (11.5, 4, 2, 6)
    assert h["classes"]["003_cracker_box"] == {"success": 3, "n": 6}
    assert s["paper"]["methods"]["heuristic"]["overall"] == 58.2
    assert s["paper"]["n_tasks"] == 146
    assert s["paper"]["direct_rate"] == pytest.approx(75.7)


def test_write_report_writes_plots_and_links_them(tmp_path, records):
    meta = {"command": "rb eval --tasks 6", "machine": "test"}
    path = er.write_report(records, tmp_path / "out", meta)
    text = path.read_text()
    pngs = sorted((tmp_path / "out").glob("*.png"))
    assert [p.name for p in pngs] == sorted(
        ["success.png", "planning_time.png", "trajectory_length.png", "class_success.png", "failure_stages.png"]
    )
    for p in pngs:
        assert p.read_bytes()[:8] == PNG and p.stat().st_size > 1000
        assert f"]({p.name})" in text
    assert "- **command**: rb eval --tasks 6" in text
    assert "| heuristic (paper) | 71.9 | 81.0 | 58.2 |" in text
    assert "| place_ik | 3 | 0 | 0 |" in text
    assert "| 003_cracker_box | 50.0 (3/6) |" in text
    for g in ("i_shape", "l_shape"):
        assert json.loads((tmp_path / "out" / f"{g}.json").read_text()) == er.summary_json(records, g)
    with pytest.raises(ConfigError):
        er.write_report([], tmp_path / "empty", meta)


def test_ablations_are_tabulated_apart_on_the_pairs_all_of_them_ran(tmp_path, records):
    # A variant of reorientbot on seed 0 only: it solves tasks 0-2 of the six.
    variant = [record("reorientbot_k1", t, 0, True, t < 3) for t in range(6)]
    rs = records + variant
    variants = {"reorientbot_k1": "reorientbot"}
    assert eval_tables.main_methods(rs, "i_shape", variants) == ["heuristic", "reorientbot"]
    table = eval_tables.ablation_tables(rs, "i_shape", variants)["reorientbot"]
    assert [r.method for r in table] == ["reorientbot", "reorientbot_k1"]
    assert [r.n_seeds for r in table] == [1, 1]  # reorientbot restricted to the variant's seed
    assert table[0].overall == pytest.approx(500 / 6) and table[1].overall == 50.0
    assert table[0].n_common == 2  # tasks 0 and 2: both solved (reorientbot fails task 1 on seed 0)
    s = er.summary_json(rs, "i_shape", variants)
    assert list(s["methods"]) == ["heuristic", "reorientbot"]  # the main table's timing is not narrowed
    assert s["methods"]["heuristic"]["n_common"] == 4
    assert s["ablations"]["reorientbot"]["reorientbot_k1"]["overall"] == 50.0
    text = er.write_report(rs, tmp_path / "out", {}, variants).read_text()
    assert "### Ablations of reorientbot" in text and "| reorientbot_k1 | 100.0 | 50.0 | 50.0 |" in text


def test_failures_csv_lists_every_failed_run_with_its_stage(tmp_path, records):
    import csv

    n = er.write_failures(records, tmp_path / "failures.csv")
    with open(tmp_path / "failures.csv") as f:
        rows = list(csv.DictReader(f))
    failed = [r for r in records if r["method"] != "direct" and not r["success"]]
    assert n == len(rows) == len(failed) > 0
    assert tuple(rows[0]) == er.FAILURE_COLUMNS
    assert {r["failure_stage"] for r in rows} <= {"placed_off_goal", "reorient_plan", "execution_contact"}
    assert rows == sorted(rows, key=lambda r: (r["gripper"], r["method"], int(r["run_seed"]), r["task"]))


def test_rest_summary_counts_the_compared_reorientations(records):
    rs = [dict(r) for r in records]
    compared = [r for r in rs if r["method"] == "reorientbot" and r["gripper"] == "i_shape"][:4]
    for r, same, err in zip(compared, (True, True, True, False), (0.002, 0.004, 0.006, 0.2), strict=True):
        r.update(rest_same_face=same, rest_position_error_m=err, rest_tilt_deg=0.0 if same else 90.0)
    compared[0].update(rest_same_face_from_release=True, release_offset_m=0.01)  # one record with the release
    (row,) = eval_tables.rest_summary(rs, "i_shape")
    assert (row.method, row.n, row.same_face) == ("reorientbot", 4, 75.0)
    assert row.same_face_from_release == 100.0 and row.median_release_offset_m == 0.01
    assert row.median_position_error_m == pytest.approx(0.005) and row.median_tilt_deg == 0.0
    assert er.summary_json(rs, "i_shape")["methods"]["reorientbot"]["rest"]["same_face"] == 75.0
