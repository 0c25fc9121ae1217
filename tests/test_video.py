"""Videos of executed tasks (rb.video): the recorder's sampling on simulated time, the trajectory file, the MP4 and
its captions, the GIF fallback, a run without OpenGL, `rb run --no-video`, and `rb eval --videos failed`.

One reorienting run on the small pile (task 3:front, the heuristic: pick, reorient, settle, regrasp, place) is
shared by the tests; videos are rendered small, from short stretches of it, and the MP4s read back with imageio.
"""

import json
import shutil
import sys
from types import SimpleNamespace

import imageio.v2 as imageio
import numpy as np
import pytest
from PIL import Image

from rb import cli, eval_units, pipeline, task_execution, video
from rbcore.errors import RenderError
from sim import render
from sim.suction import Suction

SMALL = video.VideoSettings(width=160, height=120)
TIMING = ("wall_s", "planning_s", "task_planning_s")  # wall-clock fields of an eval record


@pytest.fixture(scope="module")
def reoriented(task_scene):
    """(result, trajectory) of the heuristic on the small pile's task 3:front, recorded, and its result without
    the recorder."""
    recorder = video.Recorder()
    result = pipeline.run_task(task_scene, method="heuristic", seed=0, recorder=recorder)
    assert result.reoriented and result.placed, result.failure
    plain = pipeline.run_task(task_scene, method="heuristic", seed=0)
    return result, recorder.trajectory(), plain


def _stretch(trajectory: video.Trajectory, start: int, n: int) -> video.Trajectory:
    """``n`` consecutive samples from ``start``."""
    s = slice(start, start + n)
    return video.Trajectory(trajectory.time[s], trajectory.qpos[s], trajectory.stage[s])


def _first(trajectory: video.Trajectory, stage: str) -> int:
    return int(np.flatnonzero(trajectory.stage == video.STAGES.index(stage))[0])


def test_the_recorder_samples_once_per_frame_period_of_simulated_time():
    # A step of 3 ms does not divide the 40 ms period: each sample is the step nearest after its frame time.
    m = SimpleNamespace(opt=SimpleNamespace(timestep=0.003))
    d = SimpleNamespace(time=0.0, qpos=np.zeros(2))
    recorder = video.Recorder(fps=25)
    recorder(m, d)
    for k in range(1, 1001):  # 3 s
        d.time = 0.003 * k
        d.qpos = np.array([d.time, -d.time])
        if k == 500:
            recorder.stage = "reorient"
        recorder(m, d)
    t = recorder.trajectory()
    assert len(t.time) == 76  # 0, 0.04, ..., 3.0
    np.testing.assert_allclose(t.time, np.arange(76) * 0.04, atol=0.0015 + 1e-9)
    np.testing.assert_array_equal(t.qpos[:, 0], t.time)  # the state of the step sampled
    switch = np.flatnonzero(t.stage)[0]
    assert t.stage[:switch].max() == 0 and t.time[switch] >= 1.5 and t.time[switch - 1] < 1.5
    with pytest.raises(Exception, match="unknown video stage 'lunch'"):
        recorder.stage = "lunch"


def test_motion_names_map_onto_the_five_stages():
    names = ("reorient/reach", "reorient/lift", "reorient/insert")
    assert [video.motion_stage(n, reoriented=False) for n in names] == ["pick", "pick", "reorient"]
    assert video.motion_stage("place/seek", reoriented=False) == "pick"  # direct pick-and-place
    assert video.motion_stage("place/approach", reoriented=True) == "regrasp"
    assert video.motion_stage("place/retreat", reoriented=True) == "place"


def test_a_run_records_its_stages_in_order_without_changing_its_result(reoriented, task_scene, tmp_path):
    result, t, plain = reoriented
    np.testing.assert_allclose(np.diff(t.time), 1 / video.FPS, atol=task_scene.world.model.opt.timestep)
    assert t.time[0] == 0.0 and result.execution_time - 1 / video.FPS < t.time[-1] <= result.execution_time
    runs = [video.STAGES[i] for k, i in enumerate(t.stage) if k == 0 or i != t.stage[k - 1]]
    assert runs == ["pick", "reorient", "settle", "regrasp", "place"]
    # The recorder only reads the simulation: the same result as without it, wall-clock fields aside.
    wall = ("planning_time", "reorient_planning_time", "arm_motion_times")
    same = {k: v for k, v in pipeline.result_to_json(result).items() if k not in wall}
    assert same == {k: v for k, v in pipeline.result_to_json(plain).items() if k in same}
    # The trajectory file holds the documented arrays (the format `rb view` reads).
    path = t.save(tmp_path / video.TRAJECTORY_FILE)
    with np.load(path, allow_pickle=False) as z:
        assert set(z.files) == {"time", "qpos", "stage", "stages"}
        assert z["time"].dtype == np.float64 and z["qpos"].shape == (len(t.time), task_scene.world.model.nq)
        assert z["stage"].dtype.kind == "i" and list(z["stages"]) == list(video.STAGES)
    back = video.Trajectory.load(path)
    np.testing.assert_array_equal(back.qpos, t.qpos)
    assert back.stages == video.STAGES


def _render_or_skip(fn, *args, **kwargs):
    v = fn(*args, **kwargs)
    if v.path is None and "OpenGL" in v.note:
        pytest.skip(v.note)
    return v


def _stage_band(frame: np.ndarray) -> np.ndarray:
    """The left half of the top band, where the stage is written."""
    return frame[: round(frame.shape[0] * 0.075), : frame.shape[1] // 2].astype(float)


def test_an_mp4_plays_in_real_time_and_its_caption_follows_the_stage(reoriented, task_scene, tmp_path):
    result, t, _ = reoriented
    i = _first(t, "reorient")
    part = _stretch(t, i - 30, 60)  # 2.4 s: 30 samples of the pick, 30 of the reorientation
    v = _render_or_skip(
        video.write_video, task_scene.world.model, part, video.captions(result), tmp_path / "v", settings=SMALL
    )
    assert v.path == tmp_path / "v.mp4" and v.note == "" and v.frames == 60 and v.seconds == pytest.approx(2.4)
    reader = imageio.get_reader(v.path)
    meta = reader.get_meta_data()
    assert meta["fps"] == 25 and meta["duration"] == pytest.approx(2.4, abs=0.05) and meta["size"] == (160, 120)
    decoded = [frame for frame in reader]
    assert len(decoded) == 60
    pick, reorient = decoded[10:29], decoded[31:50]
    same = max(np.abs(_stage_band(a) - _stage_band(pick[0])).mean() for a in pick)
    other = np.abs(_stage_band(reorient[0]) - _stage_band(pick[-1])).mean()
    assert other > 5 * max(same, 0.2), (same, other)
    # The result replaces the title in the last two seconds.
    bottom = [f[-9:].astype(float) for f in (decoded[5], decoded[-1])]
    assert np.abs(bottom[0] - bottom[1]).mean() > 3


def test_without_imageio_ffmpeg_the_video_is_a_gif_and_the_note_says_so(reoriented, task_scene, tmp_path, monkeypatch):
    result, t, _ = reoriented
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # `import imageio_ffmpeg` raises ImportError
    part = _stretch(t, _first(t, "settle"), 20)  # 0.8 s: padded to the result's 2 s
    v = _render_or_skip(
        video.write_video, task_scene.world.model, part, video.captions(result), tmp_path / "v", settings=SMALL
    )
    assert v.path == tmp_path / "v.gif" and "imageio-ffmpeg" in v.note and "\n" not in v.note
    with Image.open(v.path) as gif:
        durations = []
        for k in range(gif.n_frames):
            gif.seek(k)
            durations.append(gif.info["duration"])
    # 12.5 frames/s for 2 s (Pillow keeps a run of identical frames, the padding, as one of their summed duration).
    assert v.frames == 25 and v.seconds == 2.0 and sum(durations) == 2000 and durations[0] == 80


def _no_gl(*args, **kwargs):
    raise RenderError(f"no OpenGL backend for MuJoCo's renderer (MUJOCO_GL=none): test\nmore; {render.INSTALL_HINT}")


@pytest.fixture
def quick_run(reoriented, task_scene, monkeypatch):
    """`rb run` on the shared run's task without planning: run_task holds the arm 0.2 s (recorded) and returns the
    shared result."""
    result = reoriented[0]

    def run_task(ts, method, seed, config, out, recorder):
        run = task_execution.TaskRun(ts, ts.new_data(), Suction(ts.world), config, out, recorder=recorder)
        run.hold(0.2)
        return result

    monkeypatch.setattr(cli, "_task_scene", lambda *args: task_scene)
    monkeypatch.setattr(pipeline, "run_task", run_task)
    return ["run", "--method", "heuristic"]


def test_without_opengl_the_run_ends_with_its_result_and_a_one_line_note(quick_run, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(render, "scene_renderer", _no_gl)
    assert cli.main([*quick_run, "--out", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    assert "success 1/1" in captured.out and "wrote" in captured.out
    notes = [line for line in captured.err.splitlines() if line.startswith("note:")]
    assert len(notes) == 1 and "no video written: no OpenGL backend" in notes[0] and "apt-get install" in notes[0]
    assert (tmp_path / video.TRAJECTORY_FILE).is_file() and not list(tmp_path.glob("video.*"))


def test_rb_run_writes_a_video_unless_told_not_to(quick_run, task_scene, tmp_path, capsys):
    assert cli.main([*quick_run, "--out", str(tmp_path / "a")]) == 0
    if "no video written" in capsys.readouterr().err:
        pytest.skip("no OpenGL backend")
    with imageio.get_reader(tmp_path / "a" / "video.mp4") as reader:
        assert reader.count_frames() == 50  # 0.2 s held, padded to the result's 2 s
    written = video.Trajectory.load(tmp_path / "a" / video.TRAJECTORY_FILE)
    assert written.time[-1] == pytest.approx(0.2)
    assert (written.task, written.gripper) == (str(task_scene.task), task_scene.gripper.name)  # what `rb view` checks
    assert cli.main([*quick_run, "--no-video", "--out", str(tmp_path / "b")]) == 0
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == [video.TRAJECTORY_FILE]
    assert cli.main([*quick_run, "--no-pictures", "--out", str(tmp_path / "c")]) == 0
    assert not (tmp_path / "c").exists()


def test_rb_eval_videos_failed_writes_the_failed_units_videos_and_the_same_records(tmp_path, monkeypatch, capsys):
    # Task seed 4, direct pick-and-place only: it plans for the right face, whose execution fails (the arm touches
    # the pile); the other faces do not plan, so nothing is executed and there is nothing to show.
    monkeypatch.setattr(video, "DEFAULT_SETTINGS", video.VideoSettings(fps=5, width=96, height=72))
    base = ["eval", "--tasks", "4", "--direct-only", "--workers", "1", "--no-report"]
    plain, filmed = tmp_path / "plain", tmp_path / "filmed"
    assert cli.main([*base, "--out", str(plain)]) == 0
    capsys.readouterr()
    filmed.mkdir()
    shutil.copy(plain / "tasks.json", filmed)  # the same task set, its pile not simulated again
    shutil.copytree(plain / "piles", filmed / "piles")
    assert cli.main([*base, "--out", str(filmed), "--videos", "failed"]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    records = {}
    for folder in (plain, filmed):
        lines = (folder / "results.jsonl").read_text().splitlines()
        records[folder] = [json.dumps({k: v for k, v in json.loads(x).items() if k not in TIMING}) for x in lines]
    assert records[plain] == records[filmed]
    assert (plain / "settings.json").read_bytes() == (filmed / "settings.json").read_bytes()
    assert not (plain / eval_units.VIDEOS_DIR).exists()
    rows = [json.loads(x) for x in records[filmed]]
    failed = {eval_units.video_name(r) for r in rows if not r["success"] and r["direct_planned"]}
    assert failed == {"i_shape_direct_4_right_seed0"}, rows
    if summary["videos"] == 0 and "no video written: no OpenGL backend" in captured.err:
        pytest.skip("no OpenGL backend")
    written = sorted((filmed / eval_units.VIDEOS_DIR).iterdir())
    assert summary["videos"] == 1 and [p.stem for p in written] == sorted(failed) and written[0].suffix == ".mp4"
    with imageio.get_reader(written[0]) as reader:
        n = reader.count_frames()
    seconds = next(r["task_execution_s"] for r in rows if eval_units.video_name(r) in failed)
    assert abs(n - 5 * seconds) <= 1  # real time at the 5 frames/s of this test
    # Videos are no setting: the folder resumes without them (nothing left to run).
    assert cli.main([*base, "--out", str(filmed)]) == 0
