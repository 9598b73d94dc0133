"""Rerun logging done by the runner: every stage output at a path shaped like the data.

Entity paths (design §4):

- ``left/image``, ``right/image``: the rectified images; 2D outputs of per-view stages live in the
  same 2D space (``left/<stage>/<output>``) so points and lines draw on the image;
- ``left/<stage>/<field>``: maps (response, arrival time, masks) as images of their own;
- ``world/thread``, ``world/keypoints``: the 3D centreline and the triangulated key points, in the
  original left camera frame (millimetres);
- ``world/cameras/left``, ``world/cameras/right``: the rectified cameras (Transform3D + Pinhole),
  static, so the 3D view shows the rig.

One timeline, ``pair``, indexes stereo pairs; invariants are static. With logging disabled every
call returns at once and no conversion is done.
"""
from __future__ import annotations

import os
import uuid
from typing import Any

import numpy as np

from .types import DataType

_POINT_COLORS = {"tip": (0, 255, 0), "end": (255, 64, 64), "turning_point": (255, 200, 0)}


def rerun_enabled_by_env() -> bool:
    return os.environ.get("RERUN", "").lower() not in ("off", "0", "false", "no")


class RunRecording:
    """A RecordingStream for one run (or one ablation), or a no-op when disabled."""

    def __init__(self, path: str | os.PathLike | None, *, recording_id: str | None = None, prefix: str = "") -> None:
        self.path = str(path) if path else None
        self.prefix = prefix.strip("/")
        self.rec = None
        if self.path:
            import rerun as rr

            self.rr = rr
            self.rec = rr.RecordingStream("suturekit", recording_id=recording_id or str(uuid.uuid4()))
            self.rec.save(self.path)

    @property
    def enabled(self) -> bool:
        return self.rec is not None

    def with_prefix(self, prefix: str) -> RunRecording:
        """The same stream, logging under ``<prefix>/...`` (ablation variants)."""
        other = object.__new__(RunRecording)
        other.__dict__.update(self.__dict__)
        other.prefix = "/".join(p for p in (self.prefix, prefix.strip("/")) if p)
        return other

    def _path(self, path: str) -> str:
        return f"{self.prefix}/{path}" if self.prefix else path

    def set_pair(self, index: int) -> None:
        if self.rec is not None:
            self.rec.set_time("pair", sequence=int(index))

    def log(self, path: str, archetype: Any, *, static: bool = False) -> None:
        if self.rec is not None:
            self.rec.log(self._path(path), archetype, static=static)

    # ------------------------------------------------------------------ the rig and the images
    def log_rig(self, rectification: Any) -> None:
        """Both rectified cameras, static, in the original left camera frame."""
        if self.rec is None:
            return
        rr = self.rr
        w, h = rectification.size
        R1 = np.asarray(rectification.R1, np.float64)
        R2 = np.asarray(rectification.R2, np.float64)
        calib = rectification.calibration
        # camera centre of the right camera in the left frame: C = -R^T T
        centre_right = (-calib.R.T @ calib.T).ravel()
        poses = {
            "left": (np.zeros(3), R1.T),
            "right": (centre_right, calib.R.T @ R2.T),
        }
        text = "\n".join(
            [f"# Calibration ({calib.image_size[0]}x{calib.image_size[1]}, baseline {calib.baseline_mm:.3f} mm)"]
            + [f"**{n}** = `{np.array2string(np.asarray(getattr(calib, n)), precision=6, separator=', ')}`  " for n in ("K1", "D1", "K2", "D2", "R", "T")]
            + [f"**P1** (rectified) = `{np.array2string(np.asarray(rectification.P1), precision=4, separator=', ')}`  ",
               f"**P2** (rectified) = `{np.array2string(np.asarray(rectification.P2), precision=4, separator=', ')}`"]
        )
        self.log("world/calibration", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)
        for view, (translation, rotation) in poses.items():
            path = f"world/cameras/{view}"
            self.log(path, rr.Transform3D(translation=translation, mat3x3=rotation), static=True)
            K = rectification.camera_matrix(view)
            self.log(path, rr.Pinhole(image_from_camera=K, resolution=[w, h], camera_xyz=rr.ViewCoordinates.RDF), static=True)

    def log_image(self, view: str, image: np.ndarray) -> None:
        if self.rec is None:
            return
        rr = self.rr
        img = image
        if img.dtype == np.uint16:
            img = (img >> 8).astype(np.uint8)
        if img.ndim == 3 and img.shape[2] == 3:
            archetype = rr.Image(img, color_model="BGR")
        else:
            archetype = rr.Image(img if img.ndim == 2 else img[..., 0])
        self.log(f"{view}/image", archetype)

    # ---------------------------------------------------------------------------- stage output
    def log_output(self, stage: str, view: str | None, name: str, dtype: DataType, value: Any) -> None:
        """Log one stage output by its type; stereo outputs (view None) use their own name as view."""
        if self.rec is None or value is None:
            return
        rr = self.rr
        base = f"{view}/{stage}/{name}" if view else f"{stage}/{name}"
        kind = dtype.name
        if kind == "field":
            field = np.asarray(value, np.float32)
            finite = np.isfinite(field)
            if not finite.all():
                field = np.where(finite, field, np.nan).astype(np.float32)
            if name == "response":
                self.log(base, rr.Image(np.nan_to_num(field, nan=0.0)))
            else:
                self.log(base, rr.DepthImage(field, colormap="turbo"))
        elif kind == "mask":
            self.log(base, rr.SegmentationImage(np.asarray(value, np.uint8)))
        elif kind == "image":
            self.log(base, rr.Image(value))
        elif kind == "point2":
            color = _POINT_COLORS.get(name, (0, 200, 255))
            self.log(base, rr.Points2D([value], radii=rr.Radius.ui_points(6.0), colors=[color], labels=[name]))
        elif kind == "scored_points2":
            pts = np.asarray(value)
            self.log(base, rr.Points2D(pts[:, :2], radii=rr.Radius.ui_points(4.0), labels=[f"{c:.2f}" for c in pts[:, 2]]))
        elif kind == "points2":
            pts = np.asarray(value)
            if name in ("left", "right") and view is None:  # matched key points of a stereo stage
                self.log(f"{name}/{stage}/keypoints", rr.Points2D(pts, radii=rr.Radius.ui_points(3.0), colors=[(255, 0, 255)]))
            else:
                self.log(base, rr.LineStrips2D([pts], radii=rr.Radius.ui_points(1.5)))
        elif kind == "points3":
            self.log(base, rr.Points3D(value))
        elif kind == "scalar":
            self.log(base, rr.Scalars(float(value)))

    def log_values(self, stage: str, view: str | None, name: str, values: np.ndarray) -> None:
        """A few numbers a plugin noted (a colour, a direction): one scalar series per entry."""
        if self.rec is None:
            return
        base = f"{view}/{stage}/{name}" if view else f"{stage}/{name}"
        self.log(base, self.rr.Scalars(np.asarray(values, np.float64).ravel()))

    def log_world(self, points_mm: np.ndarray, keypoints_mm: np.ndarray | None = None) -> None:
        if self.rec is None:
            return
        rr = self.rr
        self.log("world/thread", rr.Points3D(points_mm, radii=0.15, colors=[(255, 80, 80)]))
        self.log("world/thread/curve", rr.LineStrips3D([points_mm], radii=0.1, colors=[(255, 80, 80)]))
        if keypoints_mm is not None and len(keypoints_mm):
            self.log("world/keypoints", rr.Points3D(keypoints_mm, radii=0.25, colors=[(255, 0, 255)]))

    def send_blueprint(self, blueprint: Any) -> None:
        if self.rec is not None and blueprint is not None:
            self.rec.send_blueprint(blueprint)

    def close(self) -> None:
        if self.rec is not None:
            self.rec.flush()
            self.rec.disconnect()
            self.rec = None


def default_blueprint(pipeline: Any, prefix: str = "") -> Any:
    """Both images with their overlays, the per-view maps in tabs, and the 3D view."""
    import rerun.blueprint as rrb

    def p(path: str) -> str:
        return f"{prefix}/{path}" if prefix else path

    field_paths = {"left": [], "right": []}
    for stage in (pipeline.stages[n] for n in pipeline.order):
        if not stage.per_view:
            continue
        for oname, out in stage.plugin.outputs.items():
            if out.type.name in ("field", "mask"):
                for view in field_paths:
                    field_paths[view].append((f"{stage.name}/{oname}", p(f"{view}/{stage.name}/{oname}")))

    def overlay(view: str) -> Any:
        contents = [f"+ {p(view)}/**"] + [f"- {path}" for _, path in field_paths[view]]
        return rrb.Spatial2DView(name=f"{view}", origin=p(view), contents=contents)

    def maps(view: str) -> Any:
        views = [rrb.Spatial2DView(name=f"{view} {label}", origin=path, contents=[f"+ {path}"]) for label, path in field_paths[view]]
        return rrb.Tabs(*views) if views else rrb.TextDocumentView(name=f"{view} maps")

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(overlay("left"), overlay("right")),
            rrb.Vertical(maps("left"), maps("right")),
            rrb.Spatial3DView(name="3D", origin=p("world")),
            column_shares=[2, 2, 2],
        ),
        collapse_panels=True,
    )
