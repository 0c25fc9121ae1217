"""Tests of `rb eval` (rb.evaluation, rb.eval_tasks, rb.eval_units, rb.eval_settings): task ranges, bad input
before any work, resuming after a kill, the report."""

import json

import numpy as np
import pytest

from rb import cli, eval_settings, eval_tasks, eval_units, pipeline
from rbcore.errors import ConfigError, RbError
from sim import grippers


def test_task_seeds():
    assert eval_tasks.parse_task_seeds("0:200") == tuple(range(0, 200))
    assert eval_tasks.parse_task_seeds("17") == (17,)
    assert eval_tasks.parse_task_seeds("40:43, 3,17,41") == (3, 17, 40, 41, 42)
    assert eval_tasks.describe_task_seeds((3, 17, 40, 41, 42)) == "3, 17, 40-42"
    for bad in ("0:201", "5:5", "-1:3", "a:b", "1:2:3", "200", "3,", "3,,4"):
        with pytest.raises(ConfigError):
            eval_tasks.parse_task_seeds(bad)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--methods", "magic"], "unknown method 'magic'; known: heuristic, heuristic_screen, reorientbot"),
        (["--gripper", "v_shape"], "unknown gripper 'v_shape'"),
        (["--tasks", "150:250"], "outside 0:200"),
        (["--piles", "/no/such/piles"], "pile folder /no/such/piles does not exist"),
        (["--layout", "tall"], "unknown shelf layout 'tall'"),
        (["--config.scene=voxels"], "unknown planning scene 'voxels'"),
        (["--repeats", "0"], "at least one run seed"),
        (
            ["--methods", "reorientbot_k1", "--config.methods.reorientbot.scorers=/no/scorers"],
            "no pickable scorer for the i_shape gripper in /no/scorers",
        ),
    ],
)
def test_bad_input_fails_in_one_line_before_any_work(tmp_path, capsys, args, message):
    out = tmp_path / "ev"
    assert cli.main(["eval", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_read_results_drops_a_cut_off_line_and_rejects_a_corrupt_one(tmp_path):
    path = tmp_path / "results.jsonl"
    path.write_text('{"a": 1}\n{"a": 2}\n{"a": 3, "b"')
    assert eval_units.read_results(path) == [{"a": 1}, {"a": 2}]
    assert path.read_text() == '{"a": 1}\n{"a": 2}\n'  # cut back, ready to append
    path.write_text('{"a": 1}\nnot json\n{"a": 3}\n')
    with pytest.raises(RbError, match=r"results\.jsonl:2: corrupt record"):
        eval_units.read_results(path)


def test_eval_end_to_end_resumes_and_reports(tmp_path, capsys):
    out = tmp_path / "ev"
    # Task seed 1 (pile 1001, the power drill): direct pick-and-place does not plan for any face; the heuristic
    # reorients it.
    args = ["eval", "--tasks", "1:2", "--workers", "1", "--methods", "heuristic", "--out", str(out)]
    assert cli.main([*args, "--no-report"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["tasks"] == 3 and summary["kept"] == {"i_shape": 3}
    lines = (out / "results.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]
    assert sorted(r["method"] for r in records) == ["direct"] * 3 + ["heuristic"] * 3
    assert {r["task"] for r in records} == {"1:front", "1:right", "1:left"}
    assert len({(r["target"], r["target_class"]) for r in records}) == 1  # one target for the three faces
    for r in records:
        if r["method"] == "direct":
            assert not r["direct_planned"] and r["failure_stage"] == r["direct_stage"] != ""
        else:
            assert r["failure_stage"] == ("" if r["success"] else r["failure_stage"]) and r["run_seed"] == 0
            assert r["success"] or r["failure_stage"] in pipeline.FAILURE_STAGES, r
            assert r["planning_s"] > 0  # the method ran on every kept task
            assert (r["trajectory_rad"] is None) == (not r["reoriented"])
            # A reorientation records the poses its rest was compared from (for settling them again offline).
            for k in ("rest_planned_pose", "rest_actual_pose", "rest_released_pose"):
                assert (r[k] is not None and len(r[k]) == 7) == r["reoriented"], (k, r[k])
    tasks = json.loads((out / "tasks.json").read_text())["tasks"]
    assert tasks[0]["task_seed"] == 1 and tasks[0]["pile_seed"] == 1001
    assert (out / "piles" / "eval" / "pile_001001.json").is_file()
    # A kill mid-write leaves a cut-off last line: the rerun drops it and redoes only that unit.
    text = "\n".join(lines) + "\n"
    (out / "results.jsonl").write_text(text[: len(text) - len(lines[-1]) // 2 - 1])
    assert cli.main(args) == 0
    again = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len(again) == 6 and again[:5] == records[:5]
    assert (again[5]["task"], again[5]["method"]) == (records[5]["task"], records[5]["method"])
    # A finished run does no work again, and writes the report.
    assert cli.main(args) == 0
    assert len((out / "results.jsonl").read_text().splitlines()) == 6
    report = (out / "report.md").read_text()
    assert "heuristic (paper)" in report and "58.2" in report
    summary_json = json.loads((out / "i_shape.json").read_text())
    assert summary_json["direct"]["n_tasks"] == 3 and summary_json["methods"]["heuristic"]["n_tasks"] == 3
    assert all((out / name).stat().st_size > 0 for name in ("success.png", "failure_stages.png"))

    # Other settings into the same folder are refused before any work.
    assert cli.main([*args, "--config.final_hold=1.0"]) == 2
    assert "evaluated with other settings (config differ" in capsys.readouterr().err


def test_a_unit_that_raises_is_recorded_and_the_run_goes_on(tmp_path, capsys, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("planner exploded")

    monkeypatch.setattr(pipeline, "run_task", broken)
    out = tmp_path / "ev"
    assert cli.main(["eval", "--tasks", "1:2", "--workers", "1", "--out", str(out), "--no-report"]) == 0
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len(records) == 3 + 3  # the direct filter "failed" every task, so the heuristic ran on all three
    assert all(r["failure_stage"] == "error" and "planner exploded" in r["failure"] for r in records)


def _spec(out):
    """A one-task spec of the heuristic into ``out``."""
    return eval_settings.EvalSpec(
        out=out,
        grippers=(grippers.gripper("i_shape"),),
        methods=("heuristic",),
        tasks=(0,),
        seeds=(0,),
        pile_dir=None,
        layout="original",
        config=pipeline.default_config(),
        workers=1,
    )


def test_a_folder_gains_methods_but_a_method_keeps_its_settings(tmp_path):
    from dataclasses import replace

    spec = _spec(tmp_path)
    eval_settings.check_settings(spec)
    eval_settings.check_settings(replace(spec, methods=("heuristic", "reorientbot_k1")))  # a new method adds its block
    saved = json.loads((tmp_path / "settings.json").read_text())
    assert set(saved["methods"]) == {"heuristic", "reorientbot_k1"} and saved["methods"]["reorientbot_k1"]["top_k"] == 1
    assert "methods" not in saved["config"]
    changed = pipeline.default_config()
    changed.methods.reorientbot.n_goal_grasps = 4
    eval_settings.check_settings(replace(spec, config=changed))  # heuristic alone: its block is unchanged
    with pytest.raises(ConfigError, match=r"methods\.reorientbot_k1 differ"):
        eval_settings.check_settings(replace(spec, methods=("reorientbot_k1",), config=changed))
    changed = pipeline.default_config()
    changed.final_hold = 1.0
    with pytest.raises(ConfigError, match="config differ"):
        eval_settings.check_settings(replace(spec, config=changed))


def test_a_resume_with_other_scorer_weights_is_refused(tmp_path):
    """Retrained weights in the same folder give other results: the settings hold the weights' checksums."""
    import hashlib
    import shutil
    from dataclasses import replace

    import jax
    from flax import serialization

    from learn.scorer import default_dir

    folder = tmp_path / "scorers"
    g = grippers.gripper("i_shape")
    for kind in ("pickable", "reorientable"):
        shutil.copytree(default_dir(kind, g), folder / f"{kind}_i_shape")
    config = pipeline.default_config()
    config.methods.reorientbot.scorers = str(folder)
    spec = replace(_spec(tmp_path / "ev"), methods=("reorientbot",), config=config)
    spec.out.mkdir()
    eval_settings.check_settings(spec)
    saved = json.loads((spec.out / "settings.json").read_text())["methods"]["reorientbot"]["scorer_weights"]
    meta = json.loads((folder / "pickable_i_shape" / "scorer.json").read_text())
    assert saved == {"i_shape": {"pickable": meta["weights_sha256"], "reorientable": saved["i_shape"]["reorientable"]}}
    eval_settings.check_settings(spec)  # the same weights resume
    params = serialization.msgpack_restore((folder / "pickable_i_shape" / "weights.msgpack").read_bytes())
    blob = serialization.msgpack_serialize(jax.tree.map(lambda x: np.asarray(x) * 1.01, params))
    (folder / "pickable_i_shape" / "weights.msgpack").write_bytes(blob)
    meta["weights_sha256"] = hashlib.sha256(blob).hexdigest()
    (folder / "pickable_i_shape" / "scorer.json").write_text(json.dumps(meta))
    with pytest.raises(ConfigError, match=r"methods\.reorientbot differ"):
        eval_settings.check_settings(spec)


def test_a_folder_of_both_grippers_resumes_with_one_and_gains_the_other(tmp_path):
    from dataclasses import replace

    both = replace(
        _spec(tmp_path), methods=("reorientbot",), grippers=tuple(map(grippers.gripper, ("i_shape", "l_shape")))
    )
    one = replace(both, grippers=(grippers.gripper("i_shape"),))
    eval_settings.check_settings(one)
    eval_settings.check_settings(both)  # the L-shape's weights join the block
    weights = json.loads((tmp_path / "settings.json").read_text())["methods"]["reorientbot"]["scorer_weights"]
    assert set(weights) == {"i_shape", "l_shape"}
    eval_settings.check_settings(one)  # and a run of one gripper resumes the folder of both
    weights["l_shape"]["pickable"] = "0" * 64
    saved = json.loads((tmp_path / "settings.json").read_text())
    saved["methods"]["reorientbot"]["scorer_weights"] = weights
    (tmp_path / "settings.json").write_text(json.dumps(saved))
    eval_settings.check_settings(one)  # another gripper's weights do not bind this run
    with pytest.raises(ConfigError, match=r"methods\.reorientbot differ"):
        eval_settings.check_settings(both)


def test_settings_of_the_first_format_are_upgraded(tmp_path):
    from dataclasses import replace

    spec = _spec(tmp_path)
    old = {"layout": "original", "pile_dir": None, "pile_config": eval_settings._settings(spec)["pile_config"]}
    old["config"] = json.loads(spec.config.to_json())
    old["config"]["methods"]["reorientbot"]["top_k"] = 3  # never run in this folder: not binding
    (tmp_path / "settings.json").write_text(json.dumps(old))
    (tmp_path / "results.jsonl").write_text(json.dumps({"method": "heuristic"}) + "\n")
    eval_settings.check_settings(replace(spec, methods=("heuristic", "reorientbot")))
    saved = json.loads((tmp_path / "settings.json").read_text())
    assert saved["methods"]["reorientbot"]["top_k"] == 10 and "methods" not in saved["config"]


def test_a_folder_of_the_capsules_resumes_but_refuses_the_meshes(tmp_path):
    """Folders written before the robot had collision models ran with the capsules; the model is part of them."""
    from dataclasses import replace

    spec = _spec(tmp_path)
    old = json.loads(json.dumps(eval_settings._settings(spec)))
    del old["config"]["robot_collision"]
    (tmp_path / "settings.json").write_text(json.dumps(old))
    eval_settings.check_settings(spec)  # the default (capsules) resumes it
    meshes = pipeline.default_config()
    meshes.robot_collision = "meshes"
    with pytest.raises(ConfigError, match="config differ"):
        eval_settings.check_settings(replace(spec, config=meshes))


def test_report_only_writes_the_report_of_every_record_and_runs_nothing(tmp_path, capsys):
    out = tmp_path / "ev"
    assert cli.main(["eval", "--out", str(out), "--report-only"]) == 2
    assert "holds no results.jsonl" in capsys.readouterr().err
    out.mkdir()
    rec = {"task": "1:front", "target_class": "003_cracker_box", "gripper": "i_shape", "run_seed": 0}
    lines = [
        {**rec, "method": "direct", "direct_planned": False, "failure_stage": "pick_ik"},
        {
            **rec,
            "method": "heuristic",
            "direct_planned": False,
            "reoriented": True,
            "success": True,
            "planning_s": 0.5,
            "execution_s": 4.0,
            "trajectory_rad": 3.0,
            "task_planning_s": 1.0,
            "task_execution_s": 9.0,
            "task_trajectory_rad": 8.0,
            "robot_contacts": 0,
            "failure_stage": "",
        },
    ]
    (out / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    assert cli.main(["eval", "--out", str(out), "--report-only"]) == 0
    assert json.loads((out / "i_shape.json").read_text())["methods"]["heuristic"]["overall"] == 100.0
    assert "1 tasks (every record of the folder)" in (out / "report.md").read_text()
    assert (out / "results.jsonl").read_text().count("\n") == 2  # nothing was run


def test_piles_of_another_pile_config_are_refused(tmp_path):
    from dataclasses import replace

    from sim import pile as pile_lib

    spec = _spec(tmp_path)
    eval_settings.check_settings(spec)
    saved = json.loads((tmp_path / "settings.json").read_text())
    assert saved["pile_config"]["keep_box"] == pile_lib.default_config().keep_box
    # A folder whose settings predate the pile config's record is refused: its piles' config is not known.
    del saved["pile_config"]
    (tmp_path / "settings.json").write_text(json.dumps(saved))
    with pytest.raises(ConfigError, match="pile_config differ"):
        eval_settings.check_settings(replace(spec, methods=("heuristic",)))
    # A cached pile simulated with another config (here: without the containment rule) is refused by name.
    fresh = eval_tasks.load_pile(1000, None, str(tmp_path / "fresh"))  # simulated with today's config, saved
    assert np.allclose(eval_tasks.load_pile(1000, None, str(tmp_path / "fresh")).poses, fresh.poses, atol=1e-9)
    replace(fresh, config={**fresh.config, "keep_box": 0.0}).save(eval_tasks._pile_path(tmp_path / "old", 1000))
    with pytest.raises(ConfigError, match=r"pile 1000 in .* another pile config \(keep_box differ\)"):
        eval_tasks.load_pile(1000, None, str(tmp_path / "old"))


def test_a_second_run_on_a_busy_folder_is_refused_before_any_work(tmp_path):
    # Two runs on one folder would both run the units not yet written and append the same records twice.
    from rb import evaluation
    from rbcore import folder_lock
    from rbcore.errors import FolderBusyError

    spec = _spec(tmp_path / "ev")
    with folder_lock.locked(spec.out, "test"), pytest.raises(FolderBusyError, match="in use by another `rb eval` run"):
        evaluation.evaluate(spec, progress=False, report=False)
    assert not (spec.out / "settings.json").exists() and not (spec.out / "tasks.json").exists()
