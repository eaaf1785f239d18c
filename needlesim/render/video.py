"""Episode videos: the needle growing step by step with per-frame text, the outcome held, an optional
orbit (MP4 via imageio-ffmpeg, or GIF)."""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

from needlesim.atomic import atomic_output
from needlesim.lifetime import ffmpeg_dies_with_parent
from needlesim.limits import MAX_FPS, MAX_HOLD_SECONDS, MAX_VIDEO_FRAMES
from .camera import CameraView
from .overlay import Overlay
from .renderer import Renderer
from .style import RenderStyle

__all__ = [
    "VIDEO_SUFFIXES", "plan_frames", "plan_status", "record_episode", "record_frames", "record_plan",
    "CLOSEST_COLOR", "StepClearance", "step_clearances", "step_overlay",
]

VIDEO_SUFFIXES = (".mp4", ".gif")
"""Output formats :func:`record_frames` writes, chosen by the file name."""


def _check_frame(frame: Any, index: int, shape: tuple[int, ...] | None) -> np.ndarray:
    frame = np.asarray(frame)
    if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"frame {index} must be an (H, W, 3) uint8 image, got {frame.dtype} {frame.shape}")
    if shape is not None and frame.shape != shape:
        raise ValueError(f"frame {index} has shape {frame.shape}, the first frame had {shape}")
    return frame


def record_frames(frames: Iterable[np.ndarray], out_path: str | os.PathLike[str], fps: float = 10) -> Path:
    """Write (H, W, 3) uint8 ``frames`` as a video at ``fps`` frames per second; return the path.

    ``.mp4`` is H.264 (yuv420p, so H and W must be even) through the ffmpeg binary that
    imageio-ffmpeg ships; ``.gif`` loops. Frames are streamed, not held in memory. The
    file appears only when complete.
    """
    out_path = Path(out_path)
    suffix = out_path.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise ValueError(f"out_path {out_path} must end with one of {VIDEO_SUFFIXES}")
    if not float(fps) > 0:
        raise ValueError(f"fps must be > 0, got {fps!r}")
    # lazy: imageio/ffmpeg are needed only when a video or image is written
    import imageio.v2 as imageio

    count = 0
    with atomic_output(out_path) as tmp, ffmpeg_dies_with_parent():
        shape: tuple[int, ...] | None = None
        if suffix == ".mp4":
            writer = imageio.get_writer(
                tmp, format="FFMPEG", mode="I", fps=float(fps), codec="libx264", quality=7,
                pixelformat="yuv420p", macro_block_size=1, ffmpeg_log_level="error",
            )
        else:
            writer = imageio.get_writer(tmp, format="GIF", mode="I", duration=1000.0 / float(fps), loop=0)
        try:
            for frame in frames:
                frame = _check_frame(frame, count, shape)
                if shape is None:
                    shape = frame.shape
                    if suffix == ".mp4" and (shape[0] % 2 or shape[1] % 2):
                        raise ValueError(
                            f"MP4 (H.264 yuv420p) needs an even width and height, got {shape[1]}x{shape[0]}"
                        )
                writer.append_data(frame)
                count += 1
        except BaseException:
            # imageio's writer skips close() when its with-block fails; stop ffmpeg first,
            # so the temporary file is not written after it is removed.
            with contextlib.suppress(Exception):
                writer.close()
            raise
        writer.close()
        if count == 0:
            raise ValueError(f"no frames to write to {out_path}")
    return out_path


def plan_status(plan: Any) -> tuple[str, tuple[int, int, int]]:
    """A headline for the outcome of ``plan`` and its colour (green reached, red collision, amber otherwise)."""
    if plan.reached_target or plan.status == "reached":
        return "REACHED TARGET", (90, 235, 110)
    if plan.status == "collision":
        return "COLLISION", (255, 80, 80)
    return plan.status.replace("_", " ").upper(), (255, 190, 60)


@dataclass(frozen=True)
class StepClearance:
    """Obstacle clearance per step of a plan (signed mm; NaN without obstacles).

    Attributes:
        tip: (n + 1,) clearance of the tip after each step.
        tip_structure: (n + 1,) nearest structure's name.
        closest: (n + 1,) the smallest clearance along the path so far (4 samples a step).
        closest_structure: (n + 1,) where that is.
        closest_segment: (n + 1, 2, 3) mm, the path point and the obstacle surface point of
            that closest approach (NaN without obstacles).
    """

    tip: np.ndarray
    tip_structure: np.ndarray
    closest: np.ndarray
    closest_structure: np.ndarray
    closest_segment: np.ndarray

    def segment(self, k: int) -> list[tuple[np.ndarray, np.ndarray, tuple[float, float, float, float]]]:
        """The closest-approach line after ``k`` steps as a ``Renderer.render(segments=...)`` entry ([] if none)."""
        start, end = self.closest_segment[k]
        if not (np.all(np.isfinite(start)) and np.all(np.isfinite(end))) or np.allclose(start, end):
            return []
        return [(start, end, CLOSEST_COLOR)]


CLOSEST_COLOR = (0.2, 0.95, 0.95, 1.0)
"""Colour of the closest-approach line (cyan)."""


def step_clearances(scene: Any, plan: Any, samples_per_step: int = 4) -> StepClearance:
    """Exact (``needlesim.distance.clearance``) tip and closest-so-far clearances of ``plan`` in ``scene``."""
    n = plan.n_steps + 1
    if not tuple(getattr(scene, "obstacles", ()) or ()):
        empty = np.array([""] * n, dtype=object)
        return StepClearance(np.full(n, np.nan), empty, np.full(n, np.nan), empty, np.full((n, 2, 3), np.nan))
    # lazy: loads FCL, trimesh, scipy; needed only when this runs
    from needlesim.distance import clearance

    dense = plan.dense_points(samples_per_step)
    result = clearance(scene, dense)
    distance, structure = np.asarray(result.distance, dtype=np.float64), np.asarray(result.structure, dtype=object)
    at_pose = np.arange(n) * samples_per_step
    running = np.minimum.accumulate(distance)
    where = np.array([int(np.argmin(distance[: i + 1])) for i in at_pose])
    segment = np.stack([dense[where], np.asarray(result.nearest_point, dtype=np.float64)[where]], axis=1)
    return StepClearance(distance[at_pose], structure[at_pose], running[at_pose], structure[where], segment)


def step_overlay(renderer: Renderer, plan: Any, k: int, clearances: StepClearance | None, final: bool) -> Overlay:
    """The overlay of frame ``k`` (after ``k`` steps): step, insertion depth, clearances, status."""
    lines = [
        f"{plan.planner.upper()}  step {k}/{plan.n_steps}",
        f"insertion depth {k * plan.step_length:.0f} mm",
    ]
    if clearances is not None and np.isfinite(clearances.tip[k]):
        lines.append(f"tip clearance {clearances.tip[k]:.1f} mm ({clearances.tip_structure[k]})")
        lines.append(f"closest so far {clearances.closest[k]:.1f} mm ({clearances.closest_structure[k]}, cyan line)")
    if final:
        status, colour = plan_status(plan)
        lines.append(f"tip to target centre {np.linalg.norm(plan.positions[-1] - plan.target):.1f} mm")
    else:
        status, colour = "inserting", (255, 255, 255)
    note = renderer.split_note()
    if note:
        lines.append(note)
    legend = renderer.legend()
    if clearances is not None and clearances.segment(k):
        legend += (("closest approach", CLOSEST_COLOR),)
    return Overlay(legend=legend, text=tuple(lines), status=status, status_rgb=colour)


def plan_frames(
    renderer: Renderer,
    plan: Any,
    orbit_frames: int = 0,
    camera: str | CameraView | None = None,
    hold_frames: int = 0,
) -> Iterator[np.ndarray]:
    """Frames of ``plan``: one per step as the needle grows (``plan.n_steps + 1``), the final
    frame repeated ``hold_frames`` more times, then ``orbit_frames`` turning 360 deg about the
    superior axis with the whole path drawn.

    Each frame carries the renderer's overlay (legend, scale bar, orientation letters) and
    per-frame text: step, insertion depth, tip clearance and the status (the outcome on the
    final frame and during the hold and orbit).
    """
    pps = renderer.style.points_per_step
    dense = plan.dense_points(pps)
    clearances = step_clearances(renderer.scene, plan)
    last = plan.pose(plan.n_steps)
    for k in range(plan.n_steps + 1):
        final = k == plan.n_steps
        overlay = step_overlay(renderer, plan, k, clearances, final)
        frame = renderer.render(dense[: k * pps + 1], tip=plan.pose(k), camera=camera, overlay=overlay,
                                segments=clearances.segment(k))
        yield frame
    for _ in range(max(0, int(hold_frames))):
        yield frame
    overlay = step_overlay(renderer, plan, plan.n_steps, clearances, True)
    for view in renderer.orbit_views(orbit_frames, start=camera):
        yield renderer.render(dense, tip=last, camera=view, overlay=overlay, segments=clearances.segment(plan.n_steps))


def record_plan(
    scene: Any,
    plan: Any,
    out_path: str | os.PathLike[str],
    fps: float = 10,
    orbit_frames: int = 0,
    width: int = 640,
    height: int = 480,
    *,
    camera: str | CameraView = "auto",
    max_triangles: int | None = 100_000,
    style: RenderStyle | None = None,
    hold_seconds: float = 1.0,
    zoom: float = 1.0,
) -> Path:
    """Render ``plan`` (a ``needlesim.plan.Plan``) in ``scene`` to a video; return its path.

    The video has ``plan.n_steps + 1 + round(hold_seconds * fps) + orbit_frames`` frames:
    the needle growing one step per frame from ``camera`` (default ``"auto"``: the side
    where the path is least hidden, framed on the path and target), the final frame held
    ``hold_seconds`` showing the outcome, then an optional orbit. The target sphere is the
    plan's target and radius.
    """
    if int(orbit_frames) < 0:
        raise ValueError(f"orbit_frames must be >= 0, got {orbit_frames!r}")
    if not 0 <= float(hold_seconds) <= MAX_HOLD_SECONDS:
        raise ValueError(f"hold_seconds must be in [0, {MAX_HOLD_SECONDS:g}] s, got {hold_seconds!r}")
    if not 0 < float(fps) <= MAX_FPS:
        raise ValueError(f"fps must be in (0, {MAX_FPS:g}], got {fps!r}")
    hold = int(round(float(hold_seconds) * float(fps)))
    frames = plan.n_steps + 1 + hold + int(orbit_frames)
    if frames > MAX_VIDEO_FRAMES:
        raise ValueError(f"the video would have {frames:,} frames, more than the limit of {MAX_VIDEO_FRAMES:,} "
                         "(lower the fps, the hold or the orbit frames)")
    style = style or RenderStyle()
    if float(plan.target_radius) > 0:
        style = replace(style, target_radius=float(plan.target_radius))
    renderer = Renderer(
        scene, width, height, camera, max_triangles, style=style, target=plan.target,
        frame_points=plan.positions, focus_paths=[plan.dense_points(4)], zoom=zoom,
    )
    try:
        return record_frames(plan_frames(renderer, plan, int(orbit_frames), hold_frames=hold), out_path, fps)
    finally:
        renderer.close()


def record_episode(env: Any, out_path: str | os.PathLike[str], **kwargs: Any) -> Path:
    """Video of a ``NeedleSteeringEnv`` episode so far (growth, then orbit); ``kwargs`` as :func:`record_plan`.

    Reads ``env.unwrapped.scene`` and ``env.unwrapped.trajectory_plan()``, so wrappers are fine.
    """
    base = getattr(env, "unwrapped", env)
    if not hasattr(base, "trajectory_plan") or not hasattr(base, "scene"):
        raise TypeError(
            f"env must be a needlesim NeedleSteeringEnv (with scene and trajectory_plan), got {type(base).__name__}"
        )
    return record_plan(base.scene, base.trajectory_plan(), out_path, **kwargs)
