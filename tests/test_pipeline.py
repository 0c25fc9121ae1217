"""End-to-end tests of rb.pipeline and the `rb run` / `rb demo` commands on small tasks."""

import json

import numpy as np
import pytest

from plan.metric import SUCCESS_AUC
from rb import cli, pipeline
from sim import pile, task


@pytest.fixture(scope="module")
def direct_task(small_pile_config):
    # A 4-object pile whose cracker box can be placed front-out without reorientation.
    return task.build_task_scene(task.Task(5, "front"), "i_shape", pile=pile.simulate_pile(5, small_pile_config))


def test_direct_pick_and_place(direct_task):
    r = pipeline.run_task(direct_task, seed=0)
    assert r.direct and not r.reoriented and r.reorient_success is None
    assert r.placed and r.success and r.adds_auc > SUCCESS_AUC and r.failure == ""
    names = [m.name for m in r.motions]
    assert names[:2] == ["place/reach", "place/approach"] and names[-2:] == ["place/insert", "place/retreat"]
    assert all(m.max_tracking_error < 0.02 for m in r.motions)
    assert r.trajectory_length == pytest.approx(sum(m.length for m in r.motions))
    assert r.execution_time > sum(m.execution_time for m in r.motions)  # plus the final hold
    assert 0 < r.planning_time < 10 and r.n_checks > 0 and len(r.arm_motion_times) >= 2
    # The same seed gives the same result.
    again = pipeline.run_task(direct_task, seed=0)
    assert again.adds == r.adds and again.trajectory_length == r.trajectory_length


def test_cli_run_writes_json(tmp_path, capsys):
    out = tmp_path / "result.json"
    rc = cli.main(["run", "--task", "1001:front", "--no-pictures", "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "1001:front" in text and "plan s" in text
    raw = json.loads(out.read_text())
    assert raw["task"].startswith("1001:front") and raw["gripper"] == "i_shape"
    assert raw["success"] == (raw["placed"] and raw["adds_auc"] > SUCCESS_AUC)
    assert raw["success"] or raw["failure"]
    assert np.isclose(raw["trajectory_length"], sum(m["length"] for m in raw["motions"]))


@pytest.mark.parametrize(
    ("spec", "message"),
    [("1000:back", "unknown goal face 'back'"), ("x:front", "not an integer"), ("1000", "expected SEED:FACE")],
)
def test_bad_task_specs(spec, message, capsys):
    assert cli.main(["run", "--task", spec, "--no-pictures"]) == 2
    assert message in capsys.readouterr().err


def test_unknown_gripper_is_rejected(capsys):
    with pytest.raises(SystemExit):
        cli.main(["run", "--gripper", "v_shape"])
    assert "invalid choice" in capsys.readouterr().err


def test_heuristic_reorientation_end_to_end():
    # Seed 1006, front: the bleach bottle's goal grasps are out of reach in the pile; the heuristic reorients it.
    ts = task.build_task_scene(task.Task(1006, "front"), "i_shape")
    r = pipeline.run_task(ts, seed=0)
    assert not r.direct and r.reoriented and r.reorient_success
    assert r.placed and r.success, r.failure
    stages = {m.name.split("/")[0] for m in r.motions}
    assert stages == {"reorient", "place"}
    assert len(r.arm_motion_times) >= 4
