"""A video of an executed task: states recorded during execution, rendered and encoded afterwards.

Execution records **states, not frames**: a :class:`Recorder`, called after every simulation step
(:meth:`rb.task_execution.TaskRun.on_step`, fed by :func:`plan.execute.execute` and :func:`plan.execute.hold`, the
settle steps included), keeps ``(sim time, qpos, stage)`` once per frame period of simulated time, which costs a
copy of ``qpos`` per frame and nothing per step beyond a comparison. :func:`write_video` then renders the samples
from the overview camera (:func:`sim.render.scene_renderer`), captions them and encodes them: an MP4 (H.264,
imageio with imageio-ffmpeg) or, where imageio-ffmpeg is missing, a GIF (Pillow) at half the frame rate. Either
plays in real time: a simulated second is a second of video (planning, which takes no simulated time, is not in
it). The top band names the stage (:data:`STAGES`) and the simulated time, the bottom band the task; over the
last :data:`RESULT_SECONDS` the bottom band shows the result (ADD-S, its AUC, success or the failure stage),
the last state held still if the run was shorter.

**Trajectory file** (``trajectory.npz``, :meth:`Trajectory.save`; ``rb run`` writes it to its ``--out`` folder):
an ``np.savez_compressed`` archive of these arrays, readable with ``np.load(path)`` (no pickles):

* ``time``: (T,) float64, simulated seconds of each sample (one per frame period, the first at the run's start);
* ``qpos``: (T, nq) float64, the task world's ``qpos`` (:attr:`sim.task.TaskScene.world` ``.model``; the arm's
  joints, the gripper's and every object's free joint, in the model's order);
* ``stage``: (T,) int64, the stage of each sample, an index into ``stages``;
* ``stages``: (S,) str, the stage names (:data:`STAGES`);
* ``task``, ``gripper``: () str, the task (``SEED:FACE:INDEX``) and gripper of the run (``rb run`` writes them;
  a file without them is still read).

Stages: the motions of :func:`rb.task_execution.execute_transport` are named ``<transport>/<step>``
(:func:`motion_stage`); the steps up to the lift are the *pick* (the *regrasp* when the place transport follows a
reorientation), the rest of a ``reorient`` transport the *reorient*, the rest of the ``place`` transport (and the
final hold) the *place*; letting the reoriented object come to rest (:func:`rb.task_execution.settle_target`) is
the *settle*.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import math
import tempfile
import warnings
from collections.abc import Generator, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from rbcore.errors import ConfigError, RenderError, unknown
from sim import render

if TYPE_CHECKING:
    import mujoco

    from rb.pipeline import TaskResult

STAGES = ("pick", "reorient", "settle", "regrasp", "place")
PICK_STEPS = ("reach", "approach", "seek", "lift")  # the steps of a transport up to the lift
FPS = 25.0  # frames per simulated second
RESULT_SECONDS = 2.0  # the result is shown over the video's last seconds (the pipeline's final hold lasts 2 s)
GIF_STRIDE = 2  # a GIF keeps every second sample (12.5 frames/s): its frames are held in memory until written
TRAJECTORY_FILE = "trajectory.npz"
VIDEO_STEM = "video"  # rb run / rb demo: OUT/video.mp4 (or .gif)
EVAL_VIDEOS = ("none", "failed")  # rb eval --videos
INSTALL_FFMPEG = "pip install imageio imageio-ffmpeg"
_STAGE_COLOURS = {
    "pick": (120, 200, 255),
    "reorient": (255, 190, 90),
    "settle": (200, 160, 255),
    "regrasp": (120, 230, 170),
    "place": (255, 240, 120),
}


class VideoSettings(NamedTuple):
    """How a video is rendered: the frame rate on simulated time, the frame size and the camera view."""

    fps: float = FPS
    width: int = 640  # px (even: H.264's 4:2:0 pixels)
    height: int = 480
    view: str = "overview"  # of sim.render.VIEWS
    # Off: on a CPU renderer (llvmpipe) the two lights' shadow maps took 4/5 of a 640 x 480 frame's render time
    # (0.60 s against 0.12 s per frame, a 2-core machine shared with other work).
    shadows: bool = False


DEFAULT_SETTINGS = VideoSettings()


def motion_stage(motion: str, reoriented: bool) -> str:
    """The stage of an executed motion named ``<transport>/<step>`` (``reorient/lift``, ``place/insert``).

    Args:
      motion: The motion's name (:class:`rb.task_execution.MotionRecord`).
      reoriented: The object was put down by a reorientation before (its place transport is then the regrasp).
    """
    transport, _, step = motion.partition("/")
    if step in PICK_STEPS:
        return "regrasp" if transport == "place" and reoriented else "pick"
    return "reorient" if transport == "reorient" else "place"


class Trajectory(NamedTuple):
    """Recorded states of a run (the format of ``trajectory.npz``; see the module docstring).

    Attributes:
      time: (T,) simulated seconds.
      qpos: (T, nq) the task world's qpos.
      stage: (T,) index into ``stages``.
      stages: The stage names.
      task: The run's task (``SEED:FACE:INDEX``), or "" where not known.
      gripper: The run's gripper, or "" where not known.
    """

    time: np.ndarray
    qpos: np.ndarray
    stage: np.ndarray
    stages: tuple[str, ...] = STAGES
    task: str = ""
    gripper: str = ""

    @property
    def moved(self) -> bool:
        """Something was executed (more than the start's sample)."""
        return len(self.time) > 1

    def save(self, path: Path) -> Path:
        """Writes the trajectory file; returns its path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, np.ndarray] = {
            "time": np.asarray(self.time, dtype=np.float64),
            "qpos": np.asarray(self.qpos, dtype=np.float64),
            "stage": np.asarray(self.stage, dtype=np.int64),
            "stages": np.array(self.stages, dtype=str),
        }
        arrays |= {k: np.array(v) for k, v in (("task", self.task), ("gripper", self.gripper)) if v}
        np.savez_compressed(path, allow_pickle=False, **arrays)
        return path

    @classmethod
    def load(cls, path: Path) -> Trajectory:
        """Reads a trajectory file."""
        with np.load(Path(path), allow_pickle=False) as z:
            known = {k: str(z[k]) for k in ("task", "gripper") if k in z.files}
            return cls(z["time"], z["qpos"], z["stage"], tuple(str(s) for s in z["stages"]), **known)


class Recorder:
    """Samples ``(sim time, qpos, stage)`` once per frame period of simulated time; called after every step.

    The first call samples, then every call at or past the next frame time ``t0 + k / fps`` (to half a step), so
    that samples lie on the frame grid of the run's clock whatever the step size.

    Args:
      fps: Samples per simulated second (default: :data:`DEFAULT_SETTINGS`'s, the rate videos are encoded at).

    Attributes:
      stage: The stage of the samples taken from now on (:data:`STAGES`; set by the executing code).
    """

    def __init__(self, fps: float | None = None):
        fps = DEFAULT_SETTINGS.fps if fps is None else fps
        if not fps > 0:
            raise ConfigError(f"the video frame rate must be > 0, got {fps}")
        self.period = 1.0 / fps
        self._stage_index = 0
        self._t0: float | None = None
        self._due = -math.inf  # the next sample's time, less half a step
        self._time: list[float] = []
        self._qpos: list[np.ndarray] = []
        self._stage: list[int] = []

    def __call__(self, m: mujoco.MjModel, d: mujoco.MjData) -> None:
        if d.time < self._due:  # the call of every step: one comparison
            return
        if self._t0 is None:
            self._t0 = float(d.time)
        self._time.append(float(d.time))
        self._qpos.append(d.qpos.copy())
        self._stage.append(self._stage_index)
        self._due = self._t0 + len(self._time) * self.period - 0.5 * m.opt.timestep

    @property
    def stage(self) -> str:
        return STAGES[self._stage_index]

    @stage.setter
    def stage(self, name: str) -> None:
        if name not in STAGES:
            raise ConfigError(unknown("video stage", name, STAGES))
        self._stage_index = STAGES.index(name)

    def __len__(self) -> int:
        return len(self._time)

    def trajectory(self) -> Trajectory:
        """The samples so far."""
        nq = self._qpos[0].shape[0] if self._qpos else 0
        return Trajectory(
            time=np.array(self._time, dtype=np.float64),
            qpos=np.array(self._qpos, dtype=np.float64).reshape(len(self._qpos), nq),
            stage=np.array(self._stage, dtype=np.int64),
        )


class Captions(NamedTuple):
    """The texts of a video besides the stage: the task (bottom band) and the result (its last seconds)."""

    title: str
    result: str
    success: bool


def captions(result: TaskResult) -> Captions:
    """The captions of a task result: task, gripper, method; ADD-S, its AUC and success or the failure stage."""
    title = f"{result.task}  {result.gripper}  {result.method or 'direct'}"
    adds = f"ADD-S {100 * result.adds:.1f} cm, " if math.isfinite(result.adds) else ""
    outcome = "success" if result.success else f"failed: {result.failure_stage or 'not placed'}"
    return Captions(title, f"{adds}AUC {result.adds_auc:.3f}: {outcome}", result.success)


class Video(NamedTuple):
    """A written video (or why none was).

    Attributes:
      path: The file (``.mp4`` or ``.gif``), None when none was written.
      frames: Frames encoded (a GIF stores a run of identical ones, as the still padding, as one).
      seconds: Its playing time.
      note: One line to tell the user ("" when there is nothing to say): why no video was written, or that it is a
        GIF because imageio-ffmpeg is missing.
    """

    path: Path | None
    frames: int
    seconds: float
    note: str = ""


@functools.cache
def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    return ImageFont.load_default(size=size)


def caption(
    image: np.ndarray, stage: str, t: float, title: str, result: str | None = None, success: bool = False
) -> np.ndarray:
    """A frame with its captions: the stage and the time in a top band, the title (or the result) in a bottom one.

    Args:
      image: (h, w, 3) uint8 render.
      stage: Of :data:`STAGES`.
      t: Simulated seconds since the run's start.
      title: The task line.
      result: The result line, shown instead of the title (in green on success, else red) when given.
      success: Colours the result line.
    """
    h, w = image.shape[:2]
    band = max(12, round(h * 0.075))
    out = image.copy()
    out[:band] = out[:band] // 3  # darkened bands under the text
    out[h - band :] = out[h - band :] // 3
    pil = Image.fromarray(out)
    draw = ImageDraw.Draw(pil)
    big, small = _font(round(band * 0.72)), _font(round(band * 0.55))
    pad = band // 4
    draw.text((pad, band // 2), stage, font=big, fill=_STAGE_COLOURS.get(stage, (255, 255, 255)), anchor="lm")
    draw.text((w - pad, band // 2), f"t {t:5.2f} s", font=small, fill=(230, 230, 230), anchor="rm")
    if result is None:
        draw.text((pad, h - band // 2), title, font=small, fill=(230, 230, 230), anchor="lm")
    else:
        colour = (110, 235, 120) if success else (255, 110, 100)
        draw.text((pad, h - band // 2), result, font=big, fill=colour, anchor="lm")
    return np.asarray(pil)


def _frame_count(n_samples: int, fps: float, stride: int) -> tuple[int, int]:
    """Frames of a video of ``n_samples`` taken every ``stride``-th, and how many of them (the last) show the
    result; a run shorter than :data:`RESULT_SECONDS` is padded with its last state."""
    n_result = max(1, round(RESULT_SECONDS * fps / stride))
    return max(math.ceil(n_samples / stride), n_result), n_result


def frames(
    m: mujoco.MjModel, trajectory: Trajectory, text: Captions, settings: VideoSettings | None = None, stride: int = 1
) -> Generator[np.ndarray, None, None]:
    """The captioned frames of a trajectory, rendered one at a time (every ``stride``-th sample).

    Raises:
      RenderError: No OpenGL backend, or no states (raised at the first frame).
      ConfigError: The trajectory was sampled at another rate than ``settings.fps``.
    """
    import mujoco

    if not len(trajectory.time):
        raise RenderError("the trajectory holds no states to render")
    settings = settings or DEFAULT_SETTINGS
    period = float(np.median(np.diff(trajectory.time))) if len(trajectory.time) > 1 else 1.0 / settings.fps
    if abs(period * settings.fps - 1) > 0.1:
        raise ConfigError(
            f"the trajectory was sampled every {period:.3f} s, the video plays {settings.fps:g} frames/s; record "
            f"it with Recorder(fps={settings.fps:g})"
        )
    d = mujoco.MjData(m)
    n, n_result = _frame_count(len(trajectory.time), settings.fps, stride)
    t0 = float(trajectory.time[0])
    rendered, image = -1, np.zeros((0, 0, 3), np.uint8)
    with render.scene_renderer(m, settings.view, settings.width, settings.height, shadows=settings.shadows) as draw:
        for j in range(n):
            i = min(j * stride, len(trajectory.time) - 1)
            if i != rendered:  # the padding after a short run repeats its last state: rendered once
                d.qpos[:] = trajectory.qpos[i]
                mujoco.mj_forward(m, d)
                rendered, image = i, draw(d)
            shown = j >= n - n_result
            yield caption(
                image,
                trajectory.stages[int(trajectory.stage[i])],
                float(trajectory.time[i]) - t0,
                text.title,
                text.result if shown else None,
                text.success,
            )


def mp4_problem() -> str | None:
    """Why no MP4 can be encoded here (imageio or imageio-ffmpeg and its ffmpeg binary missing); None if it can."""
    try:
        import imageio.v2  # noqa: F401
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError) as e:
        return f"{type(e).__name__}: {e}"
    return None


def _write_mp4(images: Iterator[np.ndarray], path: Path, fps: float) -> int:
    import imageio.v2 as imageio

    n = 0
    with warnings.catch_warnings():
        # ffmpeg runs in a subprocess, forked and exec'd at once: JAX's warning against forking a multithreaded
        # process (where JAX is loaded, e.g. by the learned method's scorers) is not about that.
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        with imageio.get_writer(
            path, format="FFMPEG", mode="I", fps=fps, codec="libx264", macro_block_size=2, ffmpeg_log_level="error"
        ) as writer:
            for image in images:
                writer.append_data(image)  # type: ignore[attr-defined]
                n += 1
    return n


def _write_gif(images: Iterator[np.ndarray], path: Path, fps: float) -> int:
    pictures = [Image.fromarray(image).quantize(colors=255, method=Image.Quantize.MEDIANCUT) for image in images]
    pictures[0].save(path, save_all=True, append_images=pictures[1:], duration=round(1000 / fps), loop=0)
    return len(pictures)


def write_video(
    m: mujoco.MjModel,
    trajectory: Trajectory,
    text: Captions,
    stem: Path,
    settings: VideoSettings | None = None,
    progress: bool = False,
) -> Video:
    """Renders and encodes a trajectory to ``stem.mp4``, or ``stem.gif`` where imageio-ffmpeg is missing.

    Never raises for a missing OpenGL backend or encoder: the returned :attr:`Video.note` says, in one line, why
    no video (or a GIF) was written, so that the run that recorded the trajectory still ends with its result.

    Args:
      m: The task world's model (the trajectory's ``qpos`` are its states).
      trajectory: From :meth:`Recorder.trajectory`.
      text: :func:`captions` of the run's result.
      stem: The file's path without its suffix.
      settings: Frame rate, size and view.
      progress: A progress bar of the frames on stderr.
    """
    from tqdm import tqdm

    settings = settings or DEFAULT_SETTINGS
    if settings.view not in render.VIEWS:
        raise ConfigError(unknown("view", settings.view, render.VIEWS))
    missing = mp4_problem()
    stride = 1 if missing is None else GIF_STRIDE
    fps = settings.fps / stride
    path = Path(stem).with_suffix(".gif" if missing else ".mp4")
    total, _ = _frame_count(len(trajectory.time), settings.fps, stride)
    images = frames(m, trajectory, text, settings, stride)
    try:
        first = next(images)  # the renderer opens here: no backend, no file
    except RenderError as e:
        return Video(None, 0, 0.0, "no video written: " + " ".join(str(e).split()))
    path.parent.mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=total, desc=f"video {path.name}", unit="frame", disable=not progress)

    def counted() -> Iterator[np.ndarray]:
        for image in itertools.chain([first], images):
            bar.update()
            yield image

    with contextlib.closing(images), bar:
        n = (_write_gif if missing else _write_mp4)(counted(), path, fps)
    note = f"wrote a GIF, not an MP4: imageio-ffmpeg is unavailable ({missing}); {INSTALL_FFMPEG}" if missing else ""
    return Video(path, n, n / fps, note)


class Clip(NamedTuple):
    """A video in memory, to send from a worker to the process that writes the files: its file suffix and bytes,
    or none and the note why."""

    suffix: str
    data: bytes
    note: str = ""


def clip(m: mujoco.MjModel, trajectory: Trajectory, text: Captions, settings: VideoSettings | None = None) -> Clip:
    """:func:`write_video` into memory (through a scratch folder)."""
    with tempfile.TemporaryDirectory(prefix="rb_video_") as tmp:
        v = write_video(m, trajectory, text, Path(tmp) / VIDEO_STEM, settings)
        if v.path is None:
            return Clip("", b"", v.note)
        return Clip(v.path.suffix, v.path.read_bytes(), v.note)
